//! A grid of methods over seeds on the built-in task, run unattended: each cell is a run folder
//! `out/<method>/seed-<k>`; finished cells are kept (the sweep resumes), a cell another sweep
//! process is running is left to it (start the command twice to run two cells side by side),
//! and `table.md` and `success.png` are rewritten after every cell.
//!
//! With `--patience P` a cell trains until its success rate stops rising (evaluated every
//! `--eval-every` steps, stopped after P evaluations without a new best counted from its first
//! evaluation at 10% or more, at most `--steps`);
//! the table gives each method's best evaluation, as the paper reports the best of its
//! evaluations, and the success at the largest step every finished cell reached.

use std::path::Path;

use clap::ValueEnum;

use crate::config::{ActionKind, EncoderKind, ObservationKind, RunConfig};
use crate::error::{Error, Result};
use crate::pipeline::{check_dir, read_metrics, run};
use crate::report::plot::{bar_chart, Bar};
use crate::report::summary::Summary;
use crate::report::write_atomic;
use crate::sim::{Level, TaskKind};

/// Parses a sweep method `ACTIONS:ENCODER[-cN][:OBSERVATION]` into `base` with those choices
/// (`abs` with world-frame proprioception, see [`RunConfig::set_actions`]; the encoder with the
/// preset's learning rate for it, see [`RunConfig::set_encoder`], or `lr` for every method when
/// given; `-cN` sets the group of `equi` and `pretrain-fa`, e.g. `rel:equi-c4`).
pub fn method_config(base: &RunConfig, method: &str, lr: Option<f64>) -> Result<RunConfig> {
    let parts: Vec<&str> = method.split(':').collect();
    let bad = |what: &str, v: &str| {
        Error::Invalid(format!("sweep method '{method}': unknown {what} '{v}'"))
    };
    if !(2..=3).contains(&parts.len()) {
        return Err(Error::Invalid(format!(
            "sweep method '{method}': expected ACTIONS:ENCODER[-cN][:OBSERVATION]"
        )));
    }
    let mut c = base.clone();
    c.set_actions(
        ActionKind::from_str(parts[0], true).map_err(|_| bad("action representation", parts[0]))?,
    );
    let (encoder, group) = match parts[1].rsplit_once("-c") {
        Some((e, n)) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
            (e, Some(n.parse::<usize>().map_err(|_| bad("group order", n))?))
        }
        _ => (parts[1], None),
    };
    c.set_encoder(EncoderKind::from_str(encoder, true).map_err(|_| bad("encoder", encoder))?);
    if let Some(lr) = lr {
        c.lr = lr;
    }
    if let Some(n) = group {
        if !matches!(c.encoder, EncoderKind::Equi | EncoderKind::PretrainFa) {
            return Err(bad("group for this encoder", parts[1]));
        }
        c.group_order = n;
    }
    if let Some(o) = parts.get(2) {
        c.observation = ObservationKind::from_str(o, true).map_err(|_| bad("observation", o))?;
    }
    c.validate()?;
    Ok(c)
}

/// Runs every method over `seeds` seeds (see the module docs), each at the preset's learning
/// rate for its encoder or at `lr` when given.
pub fn sweep(
    base: &RunConfig,
    methods: &[String],
    lr: Option<f64>,
    seeds: u64,
    out: &Path,
) -> Result<()> {
    let configs: Vec<RunConfig> =
        methods.iter().map(|m| method_config(base, m, lr)).collect::<Result<_>>()?;
    std::fs::create_dir_all(out).map_err(|source| Error::Io { path: out.into(), source })?;
    let mut elsewhere = 0;
    for seed in 0..seeds {
        for c in &configs {
            let mut c = c.clone();
            c.seed = base.seed + seed;
            let dir = out.join(c.method()).join(format!("seed-{}", c.seed));
            // A finished cell counts only if it ran this configuration.
            check_dir(&dir, &c)?;
            if !dir.join("summary.json").is_file() {
                let Some(claim) = Claim::take(&dir)? else {
                    eprintln!("sweep: {} seed {} runs in another process", c.method(), c.seed);
                    elsewhere += 1;
                    continue;
                };
                eprintln!("sweep: {} seed {}", c.method(), c.seed);
                run(&c, None, &dir, true)?;
                drop(claim);
            }
            write_sweep_table(base, &configs, seeds, out)?;
        }
    }
    if elsewhere > 0 {
        eprintln!("sweep: {elsewhere} cells were left to another sweep process");
    }
    Ok(())
}

/// A cell's `claim` file, holding the process id that runs it; removed when dropped. A claim
/// whose process has ended (an interrupted sweep) is taken over.
struct Claim(std::path::PathBuf);

impl Claim {
    fn take(dir: &Path) -> Result<Option<Self>> {
        use std::io::Write;
        std::fs::create_dir_all(dir).map_err(|source| Error::Io { path: dir.into(), source })?;
        let path = dir.join("claim");
        let io = |source| Error::Io { path: path.clone(), source };
        loop {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    write!(f, "{}", std::process::id()).map_err(io)?;
                    return Ok(Some(Self(path)));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    let alive = holder
                        .trim()
                        .parse::<u32>()
                        .is_ok_and(|pid| Path::new(&format!("/proc/{pid}")).exists());
                    if alive {
                        return Ok(None);
                    }
                    std::fs::remove_file(&path).map_err(io)?;
                }
                Err(e) => return Err(io(e)),
            }
        }
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The paper's success rate (%) for a method on Stack D1 with a relative trajectory and the
/// large-FOV in-hand camera, where its tables give one.
pub fn paper_success(config: &RunConfig) -> Option<f64> {
    let stack_d1 = config.task.kind == TaskKind::Stack && config.task.level == Level::D1;
    if !stack_d1
        || config.actions != ActionKind::Rel
        || config.observation != ObservationKind::InHand
    {
        return None;
    }
    match (config.encoder, config.group_order) {
        (EncoderKind::Cnn, _) => Some(98.0),
        (EncoderKind::Equi, 8) => Some(99.3),
        (EncoderKind::PretrainFa, 8) => Some(100.0),
        _ => None,
    }
}

/// A finished cell, as the table reads it.
struct Cell {
    /// Best evaluation (%).
    best: f64,
    /// `(step, success %)` of every evaluation.
    evals: Vec<(usize, f64)>,
    steps: usize,
    /// Steps times the median step time, in minutes: the cell's training time without the
    /// pauses and resumes that its wall time may hold (`None` without its `metrics.jsonl`).
    train_minutes: Option<f64>,
}

fn read_cell(path: &Path) -> Option<Cell> {
    let s: Summary = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let evals: Vec<(usize, f64)> = s
        .evaluations
        .iter()
        .map(|e| (e.step, 100.0 * e.successes as f64 / e.episodes.max(1) as f64))
        .collect();
    let best = evals.iter().map(|e| e.1).fold(100.0 * s.success_rate, f64::max);
    let train_minutes = read_metrics(&path.with_file_name("metrics.jsonl")).ok().map(|m| {
        let mut secs: Vec<f64> = m.iter().map(|r| r.seconds).collect();
        secs.sort_by(f64::total_cmp);
        s.train_steps as f64 * secs.get(secs.len() / 2).copied().unwrap_or(0.0) / 60.0
    });
    Some(Cell { best, evals, steps: s.train_steps, train_minutes })
}

/// Mean and standard error of the mean.
fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n.max(1.0);
    let se = if v.len() > 1 {
        (v.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() / n.sqrt()
    } else {
        0.0
    };
    (mean, se)
}

fn write_sweep_table(
    base: &RunConfig,
    configs: &[RunConfig],
    seeds: u64,
    out: &Path,
) -> Result<()> {
    let cells: Vec<Vec<Cell>> = configs
        .iter()
        .map(|c| {
            (0..seeds)
                .filter_map(|s| {
                    let seed = format!("seed-{}", base.seed + s);
                    read_cell(&out.join(c.method()).join(seed).join("summary.json"))
                })
                .collect()
        })
        .collect();
    // The largest step that every finished cell evaluated.
    let common = cells.iter().flatten().map(|c| c.evals.last().map_or(0, |e| e.0)).min();
    let stop = match base.patience {
        0 => format!("{} steps", base.steps),
        p => format!("until {p} evaluations without a gain, at most {} steps", base.steps),
    };
    let paper_note = match configs.iter().any(|c| paper_success(c).is_some()) {
        true => {
            "The paper's figures are for Stack D1 with 100 demos and 84 px images cropped to 76."
        }
        false => "The paper column holds its Stack D1 figures only; this task has none here.",
    };
    let mut md = format!(
        "# Sweep: {} ({} demos, {stop}, {} episodes per evaluation every {} steps)\n\n\
         Best: each seed's best evaluation, as the paper reports the best of its evaluations. \
         Training per cell: steps times the median step time (evaluations, pauses and resumes \
         excluded). \
         {paper_note}\n\n\
         | method | seeds done | best success (mean +- s.e.) | success at step {} | per seed (best) | steps (mean) | training per cell (min) | paper |\n\
         |---|---|---|---|---|---|---|---|\n",
        base.task,
        base.demos,
        base.eval_episodes,
        base.eval_every,
        common.map_or("-".into(), |s| s.to_string()),
    );
    let mut bars = vec![];
    for (c, cells) in configs.iter().zip(&cells) {
        let best: Vec<f64> = cells.iter().map(|c| c.best).collect();
        let at: Vec<f64> = cells
            .iter()
            .filter_map(|c| c.evals.iter().find(|e| Some(e.0) == common).map(|e| e.1))
            .collect();
        let cell = |v: &[f64]| match v {
            [] => "-".to_string(),
            v => {
                let (m, se) = mean_se(v);
                format!("{m:.1} +- {se:.1}")
            }
        };
        let per: Vec<String> = best.iter().map(|r| format!("{r:.0}")).collect();
        let n = cells.len().max(1) as f64;
        let timed: Vec<f64> = cells.iter().filter_map(|c| c.train_minutes).collect();
        let steps = match cells.len() {
            0 => "-".to_string(),
            _ => format!("{:.0}", cells.iter().map(|c| c.steps as f64).sum::<f64>() / n),
        };
        let minutes = match timed.len() {
            0 => "-".to_string(),
            k if k == cells.len() => format!("{:.1}", timed.iter().sum::<f64>() / k as f64),
            k => format!("{:.1} ({k} of {})", timed.iter().sum::<f64>() / k as f64, cells.len()),
        };
        let paper = match (paper_success(c), c.encoder) {
            (Some(p), EncoderKind::PretrainFa) => format!("{p:.1} (pretrained; ours random init)"),
            (Some(p), _) => format!("{p:.1}"),
            (None, _) => "-".into(),
        };
        md.push_str(&format!(
            "| {} | {}/{seeds} | {} | {} | {} | {steps} | {minutes} | {paper} |\n",
            c.method(),
            cells.len(),
            cell(&best),
            cell(&at),
            per.join(", "),
        ));
        if !best.is_empty() {
            let (value, error) = mean_se(&best);
            bars.push(Bar {
                label: c.method().replace("-in-hand", ""),
                value,
                error,
                reference: paper_success(c),
                series: match c.actions {
                    ActionKind::Rel => 0,
                    ActionKind::Abs => 1,
                    ActionKind::Delta => 2,
                },
            });
        }
    }
    write_atomic(&out.join("table.md"), md.as_bytes())?;
    if !bars.is_empty() {
        bar_chart(
            &out.join("success.png"),
            &match bars.iter().any(|b| b.reference.is_some()) {
                true => {
                    format!("{} best success (mean +- s.e.; black line: the paper's)", base.task)
                }
                false => format!("{} best success (mean +- s.e.)", base.task),
            },
            "success (%)",
            &bars,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    #[test]
    fn methods_parse_with_their_group_and_reject_what_they_cannot_be() {
        let base = RunConfig::preset(Preset::Cpu);
        let c = method_config(&base, "rel:equi-c4", None).unwrap();
        assert_eq!(
            (c.encoder, c.group_order, c.method().as_str()),
            (EncoderKind::Equi, 4, "rel-equi-c4-in-hand")
        );
        let c = method_config(&base, "abs:pretrain-fa-c2:in-hand", None).unwrap();
        assert_eq!((c.encoder, c.group_order), (EncoderKind::PretrainFa, 2));
        assert_eq!(method_config(&base, "rel:cnn", None).unwrap().group_order, base.group_order);
        for (m, says) in [
            ("rel:cnn-c4", "group for this encoder"),
            ("rel:resnet", "encoder 'resnet'"),
            ("sideways:cnn", "action representation 'sideways'"),
            ("rel", "expected ACTIONS:ENCODER"),
        ] {
            let e = method_config(&base, m, None).unwrap_err().to_string();
            assert!(e.contains(says), "{m}: {e}");
        }
    }

    #[test]
    fn paper_figures_only_where_the_paper_has_them() {
        let base = RunConfig::preset(Preset::Cpu);
        let p = |m| paper_success(&method_config(&base, m, None).unwrap());
        assert_eq!(
            (p("rel:cnn"), p("rel:equi"), p("rel:pretrain-fa")),
            (Some(98.0), Some(99.3), Some(100.0))
        );
        assert_eq!(
            (p("rel:equi-c4"), p("abs:cnn"), p("rel:cnn:in-hand+external")),
            (None, None, None)
        );
    }

    #[test]
    fn a_live_claim_is_left_alone_and_a_dead_ones_is_taken_over() {
        let dir = std::env::temp_dir().join(format!("equi-claim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = Claim::take(&dir).unwrap().expect("a free cell is claimed");
        assert!(Claim::take(&dir).unwrap().is_none(), "this process holds it");
        drop(first);
        assert!(!dir.join("claim").exists(), "dropping a claim removes it");
        // A process id that cannot be alive: above Linux's pid_max (4194304).
        std::fs::write(dir.join("claim"), "4194999").unwrap();
        let taken = Claim::take(&dir).unwrap().expect("a dead process's claim is taken over");
        assert_eq!(
            std::fs::read_to_string(dir.join("claim")).unwrap(),
            std::process::id().to_string()
        );
        drop(taken);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
