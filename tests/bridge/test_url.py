"""Endpoint URL grammar (MAVROS mavconn): a table of valid and invalid URLs."""

import pytest

from bridge.endpoints.url import EndpointSpec, EndpointUrlError, parse_endpoint_url

VALID = [
    ("udp://:14030@127.0.0.1:14280", dict(kind="udp", bind_host="0.0.0.0", bind_port=14030, remote_host="127.0.0.1", remote_port=14280)),
    ("udp://@", dict(kind="udp", bind_host="0.0.0.0", bind_port=14555, remote_host="", remote_port=14550)),
    ("udp://127.0.0.1:0@", dict(kind="udp", bind_host="127.0.0.1", bind_port=0, remote_host="", remote_port=14550)),
    ("udp://0.0.0.0:14550@", dict(kind="udp", bind_port=14550, remote_host="")),
    ("udp://localhost:14540@localhost:14557", dict(bind_host="localhost", remote_host="localhost", remote_port=14557)),
    ("udp://[::1]:14550@[::1]:14555", dict(bind_host="::1", bind_port=14550, remote_host="::1", remote_port=14555)),
    ("UDP://:1@:2", dict(kind="udp", bind_port=1, remote_port=2)),
    ("udp-b://@:14550", dict(kind="udp-b", bind_host="0.0.0.0", bind_port=14555, remote_host="255.255.255.255", remote_port=14550)),
    ("udp-b://127.0.0.1:0@127.255.255.255:14550", dict(kind="udp-b", remote_host="127.255.255.255")),
    ("tcp://localhost", dict(kind="tcp", remote_host="localhost", remote_port=5760)),
    ("tcp://127.0.0.1:5760", dict(kind="tcp", remote_host="127.0.0.1", remote_port=5760)),
    ("tcp://", dict(kind="tcp", remote_host="localhost", remote_port=5760)),
    ("tcp-l://", dict(kind="tcp-l", bind_host="0.0.0.0", bind_port=5760)),
    ("tcp-l://127.0.0.1:0", dict(kind="tcp-l", bind_host="127.0.0.1", bind_port=0)),
    ("tcp-l://:5761/", dict(kind="tcp-l", bind_port=5761)),
    ("serial:///dev/ttyACM0:921600", dict(kind="serial", device="/dev/ttyACM0", baud=921600, hwfc=False)),
    ("serial:///dev/ttyUSB0", dict(kind="serial", device="/dev/ttyUSB0", baud=57600)),
    ("serial-hwfc:///dev/ttyS1:115200", dict(kind="serial", device="/dev/ttyS1", baud=115200, hwfc=True)),
    ("serial:///dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00:921600", dict(device="/dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00")),
]

INVALID = [
    ("", "empty URL"),
    ("127.0.0.1:14550", "missing '://'"),
    ("udpin://0.0.0.0:14540", "unknown scheme 'udpin'"),
    ("udp://:14550", "missing '@'"),
    ("udp://:1@:2@:3", "more than one '@'"),
    ("udp://:abc@", "bind port 'abc' is not a number"),
    ("udp://:70000@", "outside 0..65535"),
    ("udp://:1@host:0", "remote port 0"),
    ("udp://:@", "has ':' but no port"),
    ("udp://bad_host!:1@", "not a valid host"),
    ("udp://::1:14550@", "IPv6"),
    ("udp://[::1:14550@", "without ']'"),
    ("udp://[127.0.0.1]:1@", "not an IPv6"),
    ("tcp://host:1@x", "'@' is only used"),
    ("tcp://host:0", "port 0 cannot be connected"),
    ("tcp://host:-1", "not a number"),
    ("serial://dev/ttyACM0", "absolute path"),
    ("serial:///dev/ttyACM0:fast", "baud rate 'fast'"),
    ("serial:///dev/ttyACM0:10", "outside 50"),
    ("serial:///", "names no device"),
    ("udp://:1@:2?ids=1,1", "query"),
]


@pytest.mark.parametrize("url,fields", VALID)
def test_valid(url, fields):
    spec = parse_endpoint_url(url)
    assert isinstance(spec, EndpointSpec)
    for k, v in fields.items():
        assert getattr(spec, k) == v, (url, k)
    assert spec.describe()


@pytest.mark.parametrize("url,needle", INVALID)
def test_invalid_has_clear_error(url, needle):
    with pytest.raises(EndpointUrlError) as exc:
        parse_endpoint_url(url)
    msg = str(exc.value)
    assert needle in msg, msg
    assert repr(url.strip()) in msg or url == ""


def test_error_names_expected_grammar():
    with pytest.raises(EndpointUrlError, match=r"expected udp://\[bind_host\]\[:port\]@\[remote_host\]\[:port\]"):
        parse_endpoint_url("udp://:14550")


def test_instance_port_offset_like_px4():
    spec = parse_endpoint_url("udp://:14030@127.0.0.1:14280").with_port_offset(3)
    assert (spec.bind_port, spec.remote_port) == (14033, 14283)
    assert parse_endpoint_url("udp://127.0.0.1:0@127.0.0.1:5").with_port_offset(2).bind_port == 0
    assert parse_endpoint_url("serial:///dev/ttyACM0:921600").with_port_offset(5).baud == 921600
    with pytest.raises(EndpointUrlError, match="outside 1..65535"):
        parse_endpoint_url("udp://:65535@:1").with_port_offset(1)


def test_config_rejects_bad_urls_at_load():
    from uam.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="bridge.gcs_urls.*missing '@'"):
        load_config(None, ["bridge.gcs_urls=['udp://:14550']"])
    with pytest.raises(ConfigError, match="bridge.fcu_url.*unknown scheme"):
        load_config(None, ["bridge.fcu_url=udpin://:1"])


def test_config_files_agree_with_defaults():
    """sitl.yaml's bridge section equals the code defaults; hardware.yaml changes only fcu_url."""
    from uam.config import load_config
    from uam.config.bridge import BridgeConfig

    sitl = load_config(None).bridge
    assert sitl == BridgeConfig()
    hw = load_config(str(__import__("uam.config.loader", fromlist=["x"]).default_config_dir() / "hardware.yaml")).bridge
    diff = {k for k in BridgeConfig.model_fields if getattr(hw, k) != getattr(sitl, k)}
    assert diff == {"fcu_url"}
    assert parse_endpoint_url(hw.fcu_url).kind == "serial"
