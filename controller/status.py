"""ControlStatus → the ControllerStatus message of the Zenoh contract."""

from __future__ import annotations

from bridge.msgs.types import ControllerKind, ControllerStatus
from controller.interface import ControlStatus


def status_message(
    status: ControlStatus, t_us: int, seq: int, controller: ControllerKind | str, stale_reason: str = ""
) -> ControllerStatus:
    """stale_reason comes from the node's watchdog; a refused sample's reason is used when it has none."""
    reason = stale_reason or (status.reject_reason if status.last_sample_rejected else "")
    return ControllerStatus(
        t_us=t_us,
        seq=seq,
        controller=ControllerKind(controller),
        engaged=status.engaged,
        e1_m=status.e1_m,
        e2_mps=status.e2_mps,
        mu_n=status.mu_n,
        rise_integral_n=status.rise_integral_n,
        fd_hat_n=status.fd_hat_n,
        u_c_n=status.u_c_n,
        layer_weight_norms=status.layer_weight_norms,
        projection_active=status.projection_active,
        thrust_saturated=status.thrust_saturated,
        tilt_saturated=status.tilt_saturated,
        rejected_samples=status.rejected_samples,
        stale_reason=reason,
    )
