#!/usr/bin/env python3
"""Cross-check ur5e-sim's dynamics against MuJoCo on random states.

    pip install mujoco
    python3 tools/sim/scripts/mujoco_check.py [--states 1000] [--sim target/release/ur5e-sim]

Builds the Menagerie model from shared/ur5e-menagerie.xml, disables contacts, joint limits
and actuators (gravity stays on), and compares qacc, the mass matrix (armature included) and
the tool-site position with `ur5e-sim dynamics`. Prints the worst relative errors.
"""
import argparse
import json
import pathlib
import subprocess

import mujoco
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=1000)
    ap.add_argument("--sim", default=str(ROOT / "target/release/ur5e-sim"))
    ap.add_argument("--xml", default=str(ROOT.parent / "shared/ur5e-menagerie.xml"))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    model = mujoco.MjModel.from_xml_path(a.xml)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT | mujoco.mjtDisableBit.mjDSBL_ACTUATION
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "attachment_site")
    rng = np.random.default_rng(a.seed)
    states = [(rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2, 2, 6), rng.uniform(-30, 30, 6)) for _ in range(a.states)]

    lines = "".join(json.dumps({"q": q.tolist(), "qdot": v.tolist(), "tau": t.tolist()}) + "\n" for q, v, t in states)
    out = subprocess.run([a.sim, "dynamics"], input=lines, capture_output=True, text=True, check=True).stdout.splitlines()

    worst = {"qacc": 0.0, "mass_matrix": 0.0, "site_pos": 0.0}
    for (q, v, t), line in zip(states, out):
        ours = json.loads(line)
        data.qpos[:] = q
        data.qvel[:] = v
        data.qfrc_applied[:] = t
        data.ctrl[:] = 0
        mujoco.mj_forward(model, data)
        m = np.zeros((6, 6))
        mujoco.mj_fullM(model, data, m)
        ref = {"qacc": data.qacc.copy(), "mass_matrix": m, "site_pos": data.site_xpos[site].copy()}
        for k, r in ref.items():
            o = np.asarray(ours[k])
            rel = np.abs(o - r).max() / max(np.abs(r).max(), 1e-12)
            worst[k] = max(worst[k], rel)
    print(f"{a.states} random states (gravity on; contacts, limits, actuators off):")
    for k, w in worst.items():
        print(f"  {k:12s} worst relative error {w:.2e}")
    ok = all(w <= 1e-6 for w in worst.values())
    print("PASS (≤ 1e-6)" if ok else "FAIL (> 1e-6)")
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
