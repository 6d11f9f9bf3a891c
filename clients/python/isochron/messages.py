"""ctypes mirrors of the ``#[repr(C)]`` messages in ``ipc-types/src/lib.rs``.

Each mirror names the iceoryx2 type of its Rust twin (``type_name``), so iceoryx2 accepts it
on the same service. ``tests/test_layouts.py`` checks every size and field offset against
``isochronctl layouts``; a mismatch there, or a message whose ``version`` differs from
:data:`VERSION`, means this package and the Rust processes disagree.
"""

import ctypes

#: Message layout version (``ipc_types::VERSION``).
VERSION = 7
#: Joints of the UR5e.
DOF = 6
#: Capacity of a tick record's latent and observation arrays.
MAX_LATENT = 32
MAX_OBS = 12
#: Capacity of a manifest's config text.
MANIFEST_TEXT = 8192
#: Capacity of a reply's text (``ipc_types::TEXT_LEN``).
TEXT_LEN = 512

_f64 = ctypes.c_double
_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64


class _Message(ctypes.Structure):
    _name = ""

    @classmethod
    def type_name(cls) -> str:
        return "isochron::" + cls.__name__

    def to_dict(self) -> dict:
        out = {}
        for name, _ in self._fields_:
            v = getattr(self, name)
            if isinstance(v, ctypes.Array):
                v = text(v) if name == "message" else list(v)
            elif isinstance(v, ctypes.Structure):
                v = v.to_dict()
            out[name] = v
        return out


def text(field) -> str:
    """A fixed-size UTF-8 text field (zero-padded) as a string."""
    raw = bytes(field)
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


class RobotState(_Message):
    """``robot/state``: the robot's measured state."""

    _fields_ = [
        ("version", _u32),
        ("flags", _u32),
        ("seq", _u64),
        ("stamp_ns", _u64),
        ("sim_time", _f64),
        ("q", _f64 * DOF),
        ("qd", _f64 * DOF),
        ("tau", _f64 * DOF),
        ("tool_pos", _f64 * 3),
        ("tool_quat", _f64 * 4),
        ("tool_vel", _f64 * 3),
        ("target_seq", _u64),
    ]


class PdTarget(_Message):
    """``robot/target``: a joint-space PD target."""

    _fields_ = [
        ("version", _u32),
        ("flags", _u32),
        ("seq", _u64),
        ("stamp_ns", _u64),
        ("state_seq", _u64),
        ("handling_ns", _u64),
        ("q", _f64 * DOF),
        ("qd", _f64 * DOF),
    ]


class SimCommand(_Message):
    """``sim/command``: a command to the simulator."""

    _fields_ = [("version", _u32), ("kind", _u32), ("value", _f64 * 4)]


class ControlCommand(_Message):
    """An operator's command to the controller (``control``)."""

    _fields_ = [("version", _u32), ("kind", _u32), ("value", _f64), ("at", _f64)]


class Percentiles(_Message):
    """Percentiles of one latency histogram, µs."""

    _fields_ = [("count", _u64), ("p50", _f64), ("p90", _f64), ("p99", _f64), ("p999", _f64), ("max", _f64)]


class Telemetry(_Message):
    """``telemetry``: the controller's status."""

    _fields_ = [
        ("version", _u32),
        ("faults", _u32),
        ("ticks", _u64),
        ("overruns", _u64),
        ("rate_hz", _f64),
        ("mode", _u32),
        ("policy", _u32),
        ("feedback_on", _u32),
        ("lifecycle", _u32),
        ("feedback_gain", _f64),
        ("speed", _f64),
        ("scale", _f64),
        ("phase", _f64),
        ("tracking_error", _f64),
        ("lag_source", _u32),
        ("calibration", _u32),
        ("lag_s", _f64),
        ("phase_bias", _f64),
        ("phase_residual", _f64),
        ("gain_schedule", _f64),
        ("start_distance_rad", _f64),
        ("start_joint", _u32),
        ("state_flags", _u32),
        ("max_start_distance_rad", _f64),
        ("calibration_progress", _f64),
        ("phase_period", _f64),
        ("wake_latency", Percentiles),
        ("compute", Percentiles),
        ("state_age", Percentiles),
        ("stages", Percentiles * 7),
    ]


class CommandReply(_Message):
    """The controller's answer to a :class:`ControlCommand`."""

    _fields_ = [("version", _u32), ("accepted", _u32), ("message", ctypes.c_uint8 * TEXT_LEN), ("telemetry", Telemetry)]


class TickRecord(_Message):
    """``controller/ticks``: one tick of the controller."""

    _fields_ = [
        ("version", _u32),
        ("faults", _u32),
        ("seq", _u64),
        ("stamp_ns", _u64),
        ("state_seq", _u64),
        ("state_age_ns", _u64),
        ("target_seq", _u64),
        ("flags", _u32),
        ("latent_dim", _u32),
        ("obs_dim", _u32),
        ("phases", _u32),
        ("speed", _f64),
        ("scale", _f64),
        ("gain", _f64),
        ("latent_flowed", _f64 * MAX_LATENT),
        ("latent", _f64 * MAX_LATENT),
        ("correction", _f64 * MAX_LATENT),
        ("desired", _f64 * MAX_OBS),
        ("measured", _f64 * MAX_OBS),
        ("target_q", _f64 * DOF),
        ("target_qd", _f64 * DOF),
        ("stage_ns", _u64 * 7),
    ]

    def to_dict(self) -> dict:
        """The record with its arrays cut to the entries in use."""
        d = super().to_dict()
        for k in ("latent_flowed", "latent", "correction"):
            d[k] = d[k][: self.latent_dim]
        for k in ("desired", "measured"):
            d[k] = d[k][: self.obs_dim]
        return d


class CommandRecord(_Message):
    """``control/log``: a command with the controller's answer."""

    _fields_ = [
        ("version", _u32),
        ("accepted", _u32),
        ("seq", _u64),
        ("stamp_ns", _u64),
        ("command", ControlCommand),
        ("message", ctypes.c_uint8 * TEXT_LEN),
    ]


class RunManifest(_Message):
    """``controller/manifest``: what the controller runs."""

    _fields_ = [
        ("version", _u32),
        ("config_len", _u32),
        ("started_ns", _u64),
        ("period_ns", _u64),
        ("config", ctypes.c_uint8 * MANIFEST_TEXT),
        ("model_sha256", ctypes.c_uint8 * 64),
    ]


class RecordProgress(_Message):
    """``recorder/progress``: how far a recorder has written (a lockstep robot waits for it)."""

    _fields_ = [
        ("version", _u32),
        ("pid", _u32),
        ("next_state_seq", _u64),
        ("stamp_ns", _u64),
        ("finished", _u32),
        ("reserved", _u32),
    ]


#: Every mirror, by its iceoryx2 type name.
ALL = {m.type_name(): m for m in (RobotState, PdTarget, SimCommand, ControlCommand, Percentiles, Telemetry,
                                  CommandReply, TickRecord, CommandRecord, RunManifest, RecordProgress)}

#: ``ControlKind`` discriminants (``ipc_types::ControlKind``).
CONTROL_KINDS = {
    "status": 1,
    "anomaly": 2,
    "slow_motion": 3,
    "reshape": 4,
    "feedback": 5,
    "feedback_gain": 6,
    "force_noise": 7,
    "calibrate": 8,
    "feedback_on": 9,
    "start": 10,
    "hold": 11,
}

#: ``Lifecycle`` discriminants (``ipc_types::Lifecycle``), as ``Telemetry.lifecycle`` carries them.
LIFECYCLE = {1: "holding", 2: "running"}

#: Bits of ``TickRecord.flags``.
TICK_HAS_STATE, TICK_SENT, TICK_FEEDBACK_ON, TICK_CALIBRATE, TICK_RELOADED, TICK_HOLDING = 1, 2, 4, 8, 16, 32
