//! CSV export of a recording, for spreadsheets and scripts: one file per service with rows.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ipc_types::state_csv;

use crate::reader::Recording;

fn writer(dir: &Path, name: &str) -> Result<(csv::Writer<std::fs::File>, PathBuf)> {
    let path = dir.join(name);
    let w = csv::Writer::from_path(&path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok((w, path))
}

fn cols(prefix: &str, n: usize) -> Vec<String> {
    (0..n).map(|i| format!("{prefix}{i}")).collect()
}

/// `name[0]`, `name[1]`, …: an array field's columns, named as in the MCAP's JSON.
fn indexed(name: &str, n: usize) -> Vec<String> {
    (0..n).map(|i| format!("{name}[{i}]")).collect()
}

/// Writes `states.csv` (the columns `ur5e-sim --record` writes, and the flags by name),
/// `targets.csv`, `ticks.csv`, `commands.csv` and `columns.csv` (every column's unit and
/// meaning) into `dir`; returns the files written.
pub fn export_csv(rec: &Recording, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = vec![];
    let f = |v: f64| format!("{v}");

    let (mut w, path) = writer(dir, "states.csv")?;
    w.write_record(state_csv::header())?;
    for s in rec.states() {
        w.write_record(state_csv::row(&s.msg, f))?;
    }
    w.flush()?;
    written.push(path);

    let (mut w, path) = writer(dir, "targets.csv")?;
    let mut header: Vec<String> = ["seq", "state_seq", "handling_ns"].iter().map(|s| s.to_string()).collect();
    header.extend(cols("q", 6));
    header.extend(cols("qd", 6));
    w.write_record(&header)?;
    for t in rec.targets() {
        let t = &t.msg;
        let mut row = vec![t.seq.to_string(), t.state_seq.to_string(), t.handling_ns.to_string()];
        row.extend(t.q.iter().chain(&t.qd).map(|v| f(*v)));
        w.write_record(&row)?;
    }
    w.flush()?;
    written.push(path);

    // Ticks: the latent and observations as wide as the recording's widest tick.
    let m = rec.ticks().iter().map(|t| t.msg.latent_dim as usize).max().unwrap_or(0);
    let n = rec.ticks().iter().map(|t| t.msg.obs_dim as usize).max().unwrap_or(0);
    let sim_time: std::collections::HashMap<u64, f64> =
        rec.states().iter().map(|s| (s.msg.seq, s.msg.sim_time)).collect();
    let (mut w, path) = writer(dir, "ticks.csv")?;
    let mut header: Vec<String> =
        ["seq", "state_seq", "t", "state_age_ns", "target_seq", "faults", "fault_names", "flags", "flag_names"]
            .iter()
            .chain(&["speed", "scale", "gain"])
            .map(|s| s.to_string())
            .collect();
    header.extend(indexed("latent_flowed", m));
    header.extend(indexed("latent", m));
    header.extend(indexed("correction", m));
    header.extend(indexed("desired", n));
    header.extend(indexed("measured", n));
    header.extend(ipc_types::STAGES.iter().map(|s| format!("{}_ns", s.replace([' ', '+'], "_").replace("__", "_"))));
    w.write_record(&header)?;
    for t in rec.ticks() {
        let t = &t.msg;
        let has_state = t.flags & ipc_types::tick_flags::HAS_STATE != 0;
        let time = if has_state { sim_time.get(&t.state_seq).copied().unwrap_or(f64::NAN) } else { f64::NAN };
        let mut row = vec![
            t.seq.to_string(),
            t.state_seq.to_string(),
            f(time),
            t.state_age_ns.to_string(),
            t.target_seq.to_string(),
            t.faults.to_string(),
            ipc_types::fault::names(t.faults).join("|"),
            t.flags.to_string(),
            ipc_types::tick_flags::names(t.flags).join("|"),
            f(t.speed),
            f(t.scale),
            f(t.gain),
        ];
        for a in [&t.latent_flowed, &t.latent, &t.correction] {
            row.extend(a[..m].iter().map(|v| f(*v)));
        }
        for a in [&t.desired, &t.measured] {
            row.extend(a[..n].iter().map(|v| f(*v)));
        }
        row.extend(t.stage_ns.iter().map(|v| v.to_string()));
        w.write_record(&row)?;
    }
    w.flush()?;
    written.push(path);

    let (mut w, path) = writer(dir, "commands.csv")?;
    // stamp_ns: when the daemon answered (CLOCK_MONOTONIC); at_sim_s: the simulated time a cut
    // was placed at (0: at once).
    w.write_record(["seq", "stamp_ns", "accepted", "kind", "value", "at_sim_s", "message"])?;
    for c in rec.commands() {
        let c = &c.msg;
        let kind = c.command.kind().map(|k| format!("{k:?}")).unwrap_or_else(|e| e.to_string());
        w.write_record([
            c.seq.to_string(),
            c.stamp_ns.to_string(),
            (c.accepted == 1).to_string(),
            kind,
            f(c.command.value),
            f(c.command.at),
            ipc_types::text_str(&c.message).to_string(),
        ])?;
    }
    w.flush()?;
    written.push(path);

    let (mut w, path) = writer(dir, "columns.csv")?;
    w.write_record(["file", "column", "unit", "meaning"])?;
    for (column, unit, meaning) in state_csv::COLUMNS {
        w.write_record(["states.csv", column, unit, meaning])?;
    }
    for row in COLUMNS {
        w.write_record(row)?;
    }
    w.flush()?;
    written.push(path);
    Ok(written)
}

/// `columns.csv`: every column of the other files with its unit (a group like `q0`…`q5` or
/// `latent[i]` is one row), after `states.csv`'s ([`state_csv::COLUMNS`]).
const COLUMNS: [[&str; 4]; 27] = [
    ["targets.csv", "seq", "", "the target's sequence number"],
    ["targets.csv", "state_seq", "", "the state it answers"],
    ["targets.csv", "handling_ns", "ns", "from the state's arrival to the target's publish"],
    ["targets.csv", "q0…q5", "rad", "the joint targets"],
    ["targets.csv", "qd0…qd5", "rad/s", "the joint velocity targets"],
    ["ticks.csv", "seq", "", "the tick's number, from 1"],
    ["ticks.csv", "state_seq", "", "the state the tick used (0: none)"],
    ["ticks.csv", "t", "s", "that state's time (empty: no state)"],
    ["ticks.csv", "state_age_ns", "ns", "the state's age at the tick"],
    ["ticks.csv", "target_seq", "", "the target the tick sent (0: none)"],
    ["ticks.csv", "faults", "bits", "ipc_types::fault"],
    ["ticks.csv", "fault_names", "", "the faults, by name, |-separated"],
    ["ticks.csv", "flags", "bits", "ipc_types::tick_flags"],
    ["ticks.csv", "flag_names", "", "the bits set, by name, |-separated"],
    ["ticks.csv", "speed scale", "", "the operator's speed factor and motion scale"],
    ["ticks.csv", "gain", "1/s", "the full feedback gain"],
    [
        "ticks.csv",
        "latent_flowed[i] latent[i] correction[i]",
        "rad (phases), 1 (amplitudes)",
        "the latent before and after the feedback, and their difference",
    ],
    [
        "ticks.csv",
        "desired[i] measured[i]",
        "the observables' (m, m/s)",
        "the model's observables (model.toml `observables`, in order)",
    ],
    ["ticks.csv", "*_ns", "ns", "the tick's stages (ipc_types::STAGES)"],
    ["commands.csv", "seq", "", "the command's number"],
    ["commands.csv", "stamp_ns", "ns", "when the daemon answered (CLOCK_MONOTONIC)"],
    ["commands.csv", "accepted", "", "true or false"],
    ["commands.csv", "kind", "", "ipc_types::ControlKind"],
    ["commands.csv", "value", "the kind's (s, N, factor, 1/s)", "the command's argument"],
    ["commands.csv", "at_sim_s", "s", "the simulated time a cut was placed at (0: at once)"],
    ["commands.csv", "message", "", "the daemon's answer"],
    ["columns.csv", "file column unit meaning", "", "this table"],
];
