"""Plots a recording: the tool's path, and the latent phase with the feedback's correction.

    pip install "./clients/python[plot]"   # this package with matplotlib and the mcap reader
    python examples/plot_mcap.py out/demo/run.mcap [--out run.png]
"""

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("recording")
parser.add_argument("--out", default="run.png")
args = parser.parse_args()

states, ticks = [], []
with open(args.recording, "rb") as f:
    for _schema, channel, message in make_reader(f).iter_messages(topics=["robot/state", "controller/ticks"]):
        (states if channel.topic == "robot/state" else ticks).append(json.loads(message.data))

sim_time = {s["seq"]: s["sim_time"] for s in states}
ticks = [t for t in ticks if t["flags"] & 1 and t["state_seq"] in sim_time]
fig, (path, phase) = plt.subplots(1, 2, figsize=(12, 4.5))
path.plot([s["tool_pos"][0] for s in states], [s["tool_pos"][1] for s in states], lw=0.6)
path.set(xlabel="x (m)", ylabel="y (m)", title="tool path", aspect="equal")
t = [sim_time[r["state_seq"]] for r in ticks]
phase.plot(t, [r["latent"][0] for r in ticks])
phase.set(xlabel="simulated time (s)", ylabel="φ (rad, unwrapped)", title="phase and feedback correction")
corr = phase.twinx()
corr.plot(t, [r["correction"][0] for r in ticks], color="tab:red", lw=0.6)
corr.set(ylabel="correction (rad)")
phase.legend(phase.get_lines() + corr.get_lines(), ["latent phase φ (rad)", "correction of φ per tick"], loc="upper left")
fig.tight_layout()
fig.savefig(args.out, dpi=120)
print(f"wrote {args.out} ({len(states)} states, {len(ticks)} ticks)")
