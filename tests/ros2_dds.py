"""A ROS 2 peer that is not ros2-client: Cyclone DDS's Python binding (PyPI `cyclonedds`),
with the ROS 2 types declared here from their .msg/.srv definitions and ROS 2's DDS naming
(`rt/` topics, `rq/…Request` and `rr/…Reply` services, `pkg::msg::dds_::Type_` type names).

    python ros2_dds.py SECONDS [SERVICE VALUE ...]

With `watch SECONDS`: every /diagnostics status with the time it arrived. Otherwise:
subscribes to /joint_states, /isochron/tick and /diagnostics for SECONDS, then calls each
SERVICE (an `isochron_msgs/srv/SetFloat64` under /isochron/) with VALUE through the Cyclone
RMW's service mapping, and prints one JSON object: what arrived, the joint states' delay from
their header stamp (the robot state's, on the Unix clock) to arrival here, and the answers.
"""

import json
import os
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, int64, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class Tick(IdlStruct, typename="isochron_msgs::msg::dds_::Tick_"):
    header: Header
    seq: uint64
    state_seq: uint64
    target_seq: uint64
    faults: uint32
    flags: uint32
    speed: float64
    scale: float64
    gain: float64
    phase: sequence[float64]
    amplitude: sequence[float64]
    correction: sequence[float64]
    desired: sequence[float64]
    measured: sequence[float64]


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


# rmw_cyclonedds_cpp's service mapping: the client's id and the call's number before the fields.
@dataclass
class SetFloat64Request(IdlStruct, typename="isochron_msgs::srv::dds_::SetFloat64_Request_"):
    client: uint64
    call: int64
    data: float64


@dataclass
class SetFloat64Response(IdlStruct, typename="isochron_msgs::srv::dds_::SetFloat64_Response_"):
    client: uint64
    call: int64
    success: bool
    message: str


def percentile(values, q):
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else None


def watch(seconds):
    """Every /diagnostics status for SECONDS, each with the unix time it arrived."""
    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    cdr = Policy.DataRepresentation(use_cdrv0_representation=True)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(50), cdr)
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=reliable)
    statuses, end = [], time.time() + seconds
    while time.time() < end:
        for d in diagnostics.take(N=10):
            s = d.status[0]
            statuses.append({"t": time.time(), "level": s.level, "message": s.message})
        time.sleep(0.005)
    print(json.dumps({"statuses": statuses}))


def main():
    if sys.argv[1] == "watch":
        return watch(float(sys.argv[2]))
    seconds = float(sys.argv[1])
    calls = list(zip(sys.argv[2::2], map(float, sys.argv[3::2])))
    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    # ROS 2 speaks XCDR1 (plain CDR); sensor data is best effort, the rest reliable.
    cdr = Policy.DataRepresentation(use_cdrv0_representation=True)
    sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(50), cdr)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(50), cdr)
    joints = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=sensor)
    ticks = DataReader(dp, Topic(dp, "rt/isochron/tick", Tick), qos=reliable)
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=reliable)

    seen = {"joint_states": 0, "ticks": 0, "diagnostics": 0}
    delays_us, first, last, tick_seqs, phases, status = [], None, None, [], [], None
    end = time.time() + seconds
    while time.time() < end:
        for js in joints.take(N=200):
            now = time.time()
            seen["joint_states"] += 1
            stamp = js.header.stamp.sec + js.header.stamp.nanosec * 1e-9
            delays_us.append((now - stamp) * 1e6)
            first = first or js
            last = js
        for t in ticks.take(N=50):
            seen["ticks"] += 1
            tick_seqs.append(t.seq)
            phases.append((t.header.stamp.sec + t.header.stamp.nanosec * 1e-9, t.phase[0] if t.phase else None))
        for d in diagnostics.take(N=10):
            seen["diagnostics"] += 1
            s = d.status[0]
            status = {"level": s.level, "name": s.name, "message": s.message, "values": {kv.key: kv.value for kv in s.values}}
        time.sleep(0.002)

    answers = []
    for k, (service, value) in enumerate(calls):
        w = DataWriter(dp, Topic(dp, f"rq/isochron/{service}Request", SetFloat64Request), qos=reliable)
        r = DataReader(dp, Topic(dp, f"rr/isochron/{service}Reply", SetFloat64Response), qos=reliable)
        time.sleep(1.0)  # discovery of the bridge's request reader and reply writer
        w.write(SetFloat64Request(client=0x15C0, call=k + 1, data=value))
        answer, deadline = None, time.time() + 5
        while answer is None and time.time() < deadline:
            for reply in r.take(N=10):
                if reply.client == 0x15C0 and reply.call == k + 1:
                    answer = {"service": service, "value": value, "success": reply.success, "message": reply.message}
            time.sleep(0.01)
        answers.append(answer or {"service": service, "value": value, "answer": None})

    print(json.dumps({
        "seen": seen,
        "names": list(first.name) if first else [],
        "first_position": list(first.position) if first else [],
        "last_position": list(last.position) if last else [],
        "delay_us": {"p50": percentile(delays_us, 0.5), "p99": percentile(delays_us, 0.99), "max": max(delays_us, default=None)},
        "tick_seqs": tick_seqs,
        "phases": phases,
        "status": status,
        "answers": answers,
    }))


if __name__ == "__main__":
    main()
