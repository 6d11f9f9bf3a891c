"""Python client for isochron's live services: ctypes mirrors of the messages
(:mod:`isochron.messages`) and subscribe/command helpers (:class:`isochron.Client`).

    import isochron
    c = isochron.Client()                 # $ISOCHRON_NAMESPACE, default "isochron"
    for tick in c.ticks():
        print(tick.seq, tick.latent[0])   # the latent phase, live
    c.command("slow_motion", 0.5)         # raises CommandRefused with the daemon's reason
"""

from . import messages
from .client import (
    Client,
    CommandRefused,
    DaemonNotRunning,
    IsochronError,
    Subscription,
    VersionMismatch,
    check_version,
)
from .messages import VERSION

__all__ = [
    "Client",
    "CommandRefused",
    "DaemonNotRunning",
    "IsochronError",
    "Subscription",
    "VersionMismatch",
    "VERSION",
    "check_version",
    "messages",
]
