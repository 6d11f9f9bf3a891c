//! Numbers and durations on every isochron command line: one syntax and one set of refusals
//! for every binary, so that `6s` means six seconds wherever a duration is asked for, and no
//! value reaches a conversion that could panic (`Duration::from_secs_f64` on NaN, a negative
//! or a huge value).
//!
//! The parsers are clap value parsers (`#[arg(value_parser = cli::seconds)]`); a refused value
//! is a usage error (exit 2) with the parser's message. Numeric options also set
//! `allow_negative_numbers = true`, so that `--factor -1` reaches the range check instead of
//! being read as an unknown flag. [`problems`] checks a whole command tree for both, and every
//! binary's tests run it.

use std::time::Duration;

/// The longest duration any option takes, s (about eleven and a half days): long enough for
/// any soak, short enough that every conversion to [`Duration`] or to clock nanoseconds is exact
/// and cannot overflow.
pub const MAX_SECONDS: f64 = 1e6;

/// A duration in seconds: `6s`, `500ms`, `10min`, `1h` or a bare number of seconds (`1.5`);
/// within [0, [`MAX_SECONDS`]].
pub fn seconds(s: &str) -> Result<f64, String> {
    let t = s.trim();
    let (num, unit) = [("ms", 1e-3), ("min", 60.0), ("h", 3600.0), ("s", 1.0)]
        .into_iter()
        .find_map(|(suffix, unit)| t.strip_suffix(suffix).map(|n| (n, unit)))
        .unwrap_or((t, 1.0));
    let v = num
        .trim()
        .parse::<f64>()
        .map_err(|_| format!("'{s}' is not a duration: write it like 6s, 500ms, 10min, 1h or 1.5 (seconds)"))?
        * unit;
    if !(v.is_finite() && (0.0..=MAX_SECONDS).contains(&v)) {
        return Err(format!("'{s}' is outside [0, {MAX_SECONDS:e}] s"));
    }
    // -0 is 0: a duration never prints as "-0 s".
    Ok(v + 0.0)
}

/// A duration, as [`seconds`] reads it.
pub fn duration(s: &str) -> Result<Duration, String> {
    seconds(s).map(Duration::from_secs_f64)
}

/// A duration above zero, as [`seconds`] reads it (a timeout, a period).
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    match seconds(s)? {
        v if v > 0.0 => Ok(v),
        _ => Err(format!("'{s}' must be above 0 s")),
    }
}

/// A finite number: NaN and the infinities are refused here; the range is checked where the
/// value is used (a command's range is the controller's, which replies with it).
pub fn number(s: &str) -> Result<f64, String> {
    let v = s.trim().parse::<f64>().map_err(|_| format!("'{s}' is not a number"))?;
    if !v.is_finite() {
        return Err(format!("'{s}' is not a finite number"));
    }
    Ok(v + 0.0)
}

/// A finite number within [lo, hi], for options whose range only this command knows.
pub fn number_in(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s| match number(s)? {
        v if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("'{s}' is outside [{lo}, {hi}]")),
    }
}

/// The highest ROS 2 domain id (ROS 2 allows 0 to 232 on Linux: the DDS ports of higher ones
/// overflow the port range).
pub const MAX_ROS_DOMAIN_ID: u16 = 232;

/// A ROS 2 domain id, 0 to [`MAX_ROS_DOMAIN_ID`]: `--domain-id` of every binary and
/// `$ROS_DOMAIN_ID`.
pub fn ros_domain_id(s: &str) -> Result<u16, String> {
    match s.trim().parse::<u16>() {
        Ok(d) if d <= MAX_ROS_DOMAIN_ID => Ok(d),
        _ => Err(format!("'{s}' is not a ROS 2 domain id (0 to {MAX_ROS_DOMAIN_ID})")),
    }
}

/// The values [`problems`] tries on every numeric option: signs, zeros, non-numbers, the
/// extremes of f64 and a duration's syntax.
pub const PROBES: [&str; 9] = ["-1", "0", "-0", "NaN", "inf", "-inf", "1e308", "6s", "abc"];

/// What is wrong with the numeric options of `cmd` and its subcommands, one line each (empty:
/// nothing): an option that reads `-1` as a flag, or a floating-point option that takes NaN, an
/// infinity, or a duration beyond [`MAX_SECONDS`], or that has no help. Each option is parsed alone, with the probe
/// values of [`PROBES`], so nothing runs.
pub fn problems(cmd: &clap::Command) -> Vec<String> {
    problems_at(cmd, cmd.get_name())
}

fn problems_at(cmd: &clap::Command, path: &str) -> Vec<String> {
    use clap::builder::Resettable::Reset;
    use std::any::TypeId;
    let mut out = Vec::new();
    for arg in cmd.get_arguments() {
        let Some(long) = arg.get_long() else { continue };
        let parser = arg.get_value_parser();
        let id = parser.type_id();
        let float = id == TypeId::of::<f64>();
        let integer = [
            TypeId::of::<u8>(),
            TypeId::of::<u16>(),
            TypeId::of::<u32>(),
            TypeId::of::<u64>(),
            TypeId::of::<usize>(),
            TypeId::of::<i32>(),
            TypeId::of::<i64>(),
        ]
        .iter()
        .any(|t| id == *t);
        let is_duration = id == TypeId::of::<Duration>();
        if !(float || integer || is_duration) {
            continue;
        }
        // The option alone: nothing it requires or conflicts with, nothing that runs.
        let alone = arg.clone().required(false).global(false).requires(Reset).conflicts_with(Reset);
        let probe = clap::Command::new("probe").no_binary_name(true).arg(alone);
        let parse = |words: &[String]| probe.clone().try_get_matches_from(words);
        for v in PROBES {
            let spaced = parse(&[format!("--{long}"), v.to_string()]);
            let joined = parse(&[format!("--{long}={v}")]);
            // Refused both ways is a usage error either way (`-inf` spaced reads as short flags).
            match (&spaced, &joined) {
                (Err(_), Err(_)) | (Ok(_), Ok(_)) => {}
                _ => out.push(format!(
                    "{path} --{long} {v}: read otherwise than --{long}={v} (set allow_negative_numbers)"
                )),
            }
            match spaced {
                Err(e) if e.exit_code() != 2 => out.push(format!("{path} --{long} {v}: exit {}", e.exit_code())),
                Err(_) => {}
                Ok(m) => {
                    let id = arg.get_id().as_str();
                    if float && m.get_many::<f64>(id).into_iter().flatten().any(|x| !x.is_finite()) {
                        out.push(format!("{path} --{long} {v}: accepted a value that is not finite"));
                    }
                    let too_long = |d: &Duration| d.as_secs_f64() > MAX_SECONDS;
                    if is_duration && m.get_many::<Duration>(id).into_iter().flatten().any(too_long) {
                        out.push(format!("{path} --{long} {v}: accepted a duration beyond {MAX_SECONDS:e} s"));
                    }
                }
            }
        }
        if arg.get_help().is_none() {
            out.push(format!("{path} --{long}: no help (say its unit and range)"));
        }
    }
    for sub in cmd.get_subcommands() {
        out.extend(problems_at(sub, &format!("{path} {}", sub.get_name())));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_duration_syntax() {
        for (s, v) in [("6s", 6.0), ("500ms", 0.5), ("10min", 600.0), ("1h", 3600.0), ("1.5", 1.5), (" 2 s ", 2.0)] {
            assert_eq!(seconds(s), Ok(v), "{s}");
        }
        assert_eq!(seconds("-0"), Ok(0.0));
        assert!(seconds("-0").unwrap().is_sign_positive());
        for bad in ["-1", "-1s", "NaN", "inf", "1e308", "2e6s", "abc", "", "6 parsecs"] {
            let e = seconds(bad).unwrap_err();
            assert!(e.contains(bad.trim()), "{bad}: {e}");
        }
        assert_eq!(duration("250ms"), Ok(Duration::from_millis(250)));
        assert!(positive_seconds("0").is_err() && positive_seconds("0.1") == Ok(0.1));
    }

    #[test]
    fn numbers_are_finite_and_ranges_name_themselves() {
        assert_eq!(number("-1"), Ok(-1.0));
        assert_eq!(number("1e308"), Ok(1e308));
        for bad in ["NaN", "inf", "-inf", "1e309", "abc", "6s"] {
            assert!(number(bad).is_err(), "{bad}");
        }
        assert_eq!(ros_domain_id("232"), Ok(232));
        assert!(ros_domain_id("233").is_err() && ros_domain_id("-1").is_err());
        let gain = number_in(0.0, 100.0);
        assert_eq!(gain("2.5"), Ok(2.5));
        assert_eq!(gain("101"), Err("'101' is outside [0, 100]".into()));
    }

    #[test]
    fn the_check_finds_each_kind_of_problem() {
        let cmd = clap::Command::new("t")
            .arg(clap::Arg::new("a").long("a").value_parser(clap::value_parser!(f64)).help("x"))
            .arg(clap::Arg::new("b").long("b").value_parser(number).allow_negative_numbers(true).help("x"))
            .subcommand(clap::Command::new("s").arg(clap::Arg::new("c").long("c").value_parser(seconds)));
        let p = problems(&cmd);
        assert!(p.iter().any(|l| l == "t --a -1: read otherwise than --a=-1 (set allow_negative_numbers)"), "{p:#?}");
        assert!(p.iter().any(|l| l == "t --a NaN: accepted a value that is not finite"), "{p:#?}");
        assert!(!p.iter().any(|l| l.starts_with("t --b")), "{p:#?}");
        assert!(p.iter().any(|l| l == "t s --c: no help (say its unit and range)"), "{p:#?}");
        // -0 is a duration the parser takes, which a flag-like reading refuses.
        assert!(p.iter().any(|l| l.starts_with("t s --c -0: read otherwise")), "{p:#?}");
    }
}
