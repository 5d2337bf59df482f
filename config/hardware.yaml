# The real vehicle: same vehicle, gains and scenario as sitl.yaml; only the
# endpoints and the data sources change (a test pins that nothing else does).
extends: sitl.yaml

bridge:
  fcu_url: "serial:///dev/ttyACM0:921600"   # PixHawk over USB; the only bridge key that changes
  # To forward to QGroundControl on the LAN add e.g. gcs_urls: ["udp-b://@:14550"]

sources:
  mocap: qualisys
  joints: dynamixel
  clock: mocap
