//! CSV export of a recording, for spreadsheets and scripts: one file per service with rows.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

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

/// Writes `states.csv` (the columns `ur5e-sim --record` writes), `targets.csv`, `ticks.csv`
/// and `commands.csv` into `dir`; returns the files written.
pub fn export_csv(rec: &Recording, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = vec![];
    let f = |v: f64| format!("{v}");

    let (mut w, path) = writer(dir, "states.csv")?;
    let mut header: Vec<String> =
        ["seq", "t", "flags", "target_seq", "x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
    header.extend(cols("q", 6));
    header.extend(cols("qd", 6));
    w.write_record(&header)?;
    for s in &rec.states {
        let s = &s.msg;
        let mut row = vec![s.seq.to_string(), f(s.sim_time), s.flags.to_string(), s.target_seq.to_string()];
        row.extend(s.tool_pos.iter().chain(&s.tool_vel).chain(&s.q).chain(&s.qd).map(|v| f(*v)));
        w.write_record(&row)?;
    }
    w.flush()?;
    written.push(path);

    let (mut w, path) = writer(dir, "targets.csv")?;
    let mut header: Vec<String> = ["seq", "state_seq", "handling_ns"].iter().map(|s| s.to_string()).collect();
    header.extend(cols("q", 6));
    header.extend(cols("qd", 6));
    w.write_record(&header)?;
    for t in &rec.targets {
        let t = &t.msg;
        let mut row = vec![t.seq.to_string(), t.state_seq.to_string(), t.handling_ns.to_string()];
        row.extend(t.q.iter().chain(&t.qd).map(|v| f(*v)));
        w.write_record(&row)?;
    }
    w.flush()?;
    written.push(path);

    // Ticks: the latent and observations as wide as the recording's widest tick.
    let m = rec.ticks.iter().map(|t| t.msg.latent_dim as usize).max().unwrap_or(0);
    let n = rec.ticks.iter().map(|t| t.msg.obs_dim as usize).max().unwrap_or(0);
    let sim_time: std::collections::HashMap<u64, f64> =
        rec.states.iter().map(|s| (s.msg.seq, s.msg.sim_time)).collect();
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
    for t in &rec.ticks {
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
    for c in &rec.commands {
        let c = &c.msg;
        let kind = crate::schema::kind_name(c.command.kind());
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
    Ok(written)
}
