"""softgait's vision bridge: robot poses over iceoryx2 for the softgait daemon."""

from .pose import (
    DEFAULT_SERVICE,
    FLAG_SIMULATED,
    FLAG_VALID,
    POSE_TYPE_NAME,
    SERVICE_SETTINGS,
    Pose,
    ServiceSettings,
)
from .transport import (
    PosePublisher,
    PoseSubscriber,
    PoseTransportError,
    PublisherSlotsFull,
    Received,
    Shutdown,
    install_termination_handler,
)

__all__ = [
    "DEFAULT_SERVICE",
    "FLAG_SIMULATED",
    "FLAG_VALID",
    "POSE_TYPE_NAME",
    "SERVICE_SETTINGS",
    "Pose",
    "PosePublisher",
    "PoseSubscriber",
    "PoseTransportError",
    "PublisherSlotsFull",
    "Received",
    "ServiceSettings",
    "Shutdown",
    "install_termination_handler",
]
