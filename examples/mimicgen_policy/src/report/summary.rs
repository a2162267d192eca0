//! The run summary (JSON and Markdown) and the Wilson score interval of a success rate.

use serde::{Deserialize, Serialize};

use crate::sim::{Closing, Release, Task};

/// The 95% Wilson score interval of `k` successes in `n` trials, as fractions.
pub fn wilson_95(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.959964f64, n as f64, k as f64 / n as f64);
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The upper median of `v` (its middle value once sorted); `None` when empty.
fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Closings of the gripper on a cube between its fingers that held nothing, with the grasp
/// test each failed (one closing can fail several).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FailedGrasps {
    /// Closings that held nothing.
    pub closings: usize,
    /// ... with the cube's centre off the pads' centre.
    pub off_centre: usize,
    /// ... with the finger axis off the cube's faces.
    pub misaligned: usize,
    /// ... with the TCP outside the cube's height.
    pub wrong_height: usize,
}

impl FailedGrasps {
    /// The counts of the closings that missed.
    pub fn count<'a>(closings: impl IntoIterator<Item = &'a Closing>) -> Self {
        closings.into_iter().filter_map(|c| c.miss.as_ref()).fold(Self::default(), |mut f, m| {
            f.closings += 1;
            f.off_centre += m.off_centre as usize;
            f.misaligned += m.misaligned as usize;
            f.wrong_height += m.wrong_height as usize;
            f
        })
    }
}

impl std::fmt::Display for FailedGrasps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (off centre {}, misaligned {}, wrong height {})",
            self.closings, self.off_centre, self.misaligned, self.wrong_height
        )
    }
}

/// Where a group of closings happened, as medians (mm) of the cube centre's offset from the
/// pads' centre, `[along the finger axis, across it]`, and of the TCP's planar travel in the
/// step of the closing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosingPlace {
    /// Closings in the group.
    pub closings: usize,
    /// Median absolute offsets.
    pub abs_offset_mm: [f64; 2],
    /// Median signed offsets (a bias of the approach in the gripper frame).
    pub signed_offset_mm: [f64; 2],
    /// Median travel.
    pub moved_mm: f64,
}

impl ClosingPlace {
    /// The medians of `closings`; `None` when there are none.
    pub fn of<'a>(closings: impl IntoIterator<Item = &'a Closing>) -> Option<Self> {
        let closings: Vec<&Closing> = closings.into_iter().collect();
        let mm =
            |f: &dyn Fn(&Closing) -> f64| median(closings.iter().map(|c| 1000.0 * f(c)).collect());
        Some(Self {
            closings: closings.len(),
            abs_offset_mm: [mm(&|c| c.offset[0].abs())?, mm(&|c| c.offset[1].abs())?],
            signed_offset_mm: [mm(&|c| c.offset[0])?, mm(&|c| c.offset[1])?],
            moved_mm: mm(&|c| c.moved)?,
        })
    }
}

impl std::fmt::Display for ClosingPlace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ([a, b], [sa, sb]) = (self.abs_offset_mm, self.signed_offset_mm);
        write!(
            f,
            "{}: {a:.1} / {b:.1} mm along / across the fingers (signed {sa:+.1} / {sb:+.1}), \
             moved {:.1} mm",
            self.closings, self.moved_mm
        )
    }
}

/// Where the closings that held a cube and those that missed it off centre happened.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClosingPlaces {
    /// Closings that held the cube.
    pub held: Option<ClosingPlace>,
    /// Closings that failed the centre test.
    pub off_centre: Option<ClosingPlace>,
}

impl ClosingPlaces {
    /// The medians of `closings`, held and off centre.
    pub fn of(closings: &[Closing]) -> Self {
        Self {
            held: ClosingPlace::of(closings.iter().filter(|c| c.miss.is_none())),
            off_centre: ClosingPlace::of(
                closings.iter().filter(|c| c.miss.is_some_and(|m| m.off_centre)),
            ),
        }
    }
}

impl std::fmt::Display for ClosingPlaces {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let show = |p: &Option<ClosingPlace>| p.as_ref().map_or("0".into(), |p| p.to_string());
        write!(f, "held {}; off centre {}", show(&self.held), show(&self.off_centre))
    }
}

/// What became of the cubes an evaluation's episodes grasped: releases on and beside their
/// targets, and grasps of cubes the task leaves where they are.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Placements {
    /// Grasps of a cube the task does not move (the green cube of Stack).
    pub wrong_picks: usize,
    /// Releases of a held cube.
    pub releases: usize,
    /// ... that left it resting on its target.
    pub on_target: usize,
    /// ... of a cube with a target, elsewhere.
    pub beside: usize,
    /// Median planar distance (cm) from the target's centre of the releases beside it.
    pub median_miss_cm: Option<f64>,
    /// Releases within 2 cm of where the cube was grasped (set down again, not carried).
    #[serde(default)]
    pub put_back: usize,
}

impl Placements {
    /// The counts of `picks` (grasped cube indices) and `releases` in `task`.
    pub fn count(task: &Task, picks: &[usize], releases: &[Release]) -> Self {
        let misses: Vec<f64> = releases
            .iter()
            .filter(|r| !r.on_target)
            .filter_map(|r| r.target_offset)
            .map(|d| 100.0 * d)
            .collect();
        Self {
            wrong_picks: picks.iter().filter(|&&c| !task.moves(c)).count(),
            releases: releases.len(),
            on_target: releases.iter().filter(|r| r.on_target).count(),
            beside: misses.len(),
            median_miss_cm: median(misses),
            put_back: releases.iter().filter(|r| r.carried < 0.02).count(),
        }
    }
}

impl std::fmt::Display for Placements {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} releases, {} on the target, {} within 2 cm of where it was grasped",
            self.releases, self.on_target, self.put_back
        )?;
        if let Some(m) = self.median_miss_cm {
            write!(f, ", {} beside it (median {m:.1} cm from its centre)", self.beside)?;
        }
        write!(f, "; {} grasps of a cube the task does not move", self.wrong_picks)
    }
}

/// One closed-loop evaluation during or after training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Optimisation steps done.
    pub step: usize,
    /// Successful episodes.
    pub successes: usize,
    /// Episodes that grasped a cube at some step (0 in logs written before it was recorded).
    #[serde(default)]
    pub grasped: usize,
    /// Episodes.
    pub episodes: usize,
}

/// What a run measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Method name (`rel-equi-c8-in-hand`).
    pub method: String,
    /// Task and level (`stack D1`).
    pub task: String,
    /// Seed.
    pub seed: u64,
    /// Demonstrations trained on.
    pub demos: usize,
    /// Final success rate in [0, 1].
    pub success_rate: f64,
    /// 95% Wilson interval of the success rate.
    pub success_ci95: (f64, f64),
    /// Successful / total episodes of the final evaluation.
    pub successes: usize,
    /// Episodes of the final evaluation that grasped a cube at some step.
    pub grasped: usize,
    /// Closings of the final evaluation that held nothing, by cause.
    #[serde(default)]
    pub failed_grasps: FailedGrasps,
    /// Where the final evaluation's closings held a cube or missed it off centre.
    #[serde(default)]
    pub closing_places: ClosingPlaces,
    /// Releases and wrong grasps of the final evaluation.
    #[serde(default)]
    pub placements: Placements,
    /// Episodes of the final evaluation.
    pub episodes: usize,
    /// Mean episode length (steps), all episodes.
    pub mean_episode_length: f64,
    /// Mean length of the successful episodes.
    pub mean_success_length: Option<f64>,
    /// Every evaluation (success over training).
    pub evaluations: Vec<EvalPoint>,
    /// Optimisation steps.
    pub train_steps: usize,
    /// Final training loss (mean of the last 50 steps).
    pub final_loss: f64,
    /// Seconds generating demonstrations.
    pub generate_seconds: f64,
    /// Seconds of the optimisation steps, summed over every segment of a resumed run
    /// (evaluations and checkpoints excluded).
    pub train_seconds: f64,
    /// Seconds of the final evaluation.
    pub eval_seconds: f64,
    /// Seconds per action chunk at batch 1 (encoder + all denoising steps).
    pub chunk_latency_seconds: f64,
    /// Mean seconds per batched evaluation call, and its mean batch size.
    pub batched_call_seconds: f64,
    /// Mean batch of the evaluation calls.
    pub batched_call_size: f64,
    /// Policy parameters.
    pub parameters: usize,
    /// Sampled rotations of the final evaluation that Gram-Schmidt could not decode, executed
    /// as "no turn" (absent in reports written before it was counted).
    #[serde(default)]
    pub repaired_rotations: usize,
    /// Wall time of the command that finished the run (for a resumed run, its last segment).
    pub wall_seconds: f64,
    /// The demonstration file trained on, for runs on a robomimic/MimicGen file (no
    /// closed-loop evaluation runs then: its simulator is not built in).
    #[serde(default)]
    pub dataset: Option<crate::config::DatasetSource>,
}

impl Summary {
    /// The Markdown report.
    pub fn markdown(&self) -> String {
        if let Some(d) = &self.dataset {
            return self.dataset_markdown(d);
        }
        let pct = |x: f64| format!("{:.1}%", 100.0 * x);
        let mut s = format!(
            "# {} on {}\n\n| | |\n|---|---|\n\
             | success | **{}** ({}/{}), 95% CI [{}, {}] |\n\
             | grasped a cube | {}/{} |\n\
             | closings on a cube that held nothing | {} |\n\
             | where the fingers closed (median cube offset, TCP travel in that step) | {} |\n\
             | releases of a held cube | {} |\n\
             | episode length | {:.1} steps (successful: {}) |\n\
             | demos / seed | {} / {} |\n\
             | training | {} steps, final loss {:.4}, {:.1} s |\n\
             | generation | {:.1} s |\n\
             | evaluation | {:.1} s |\n\
             | latency per action chunk (batch 1) | {:.1} ms |\n\
             | batched evaluation call | {:.1} ms for {:.1} episodes |\n\
             | parameters | {} |\n\
             | sampled rotations replaced by \"no turn\" | {} |\n\
             | wall time | {:.1} s |\n\n",
            self.method,
            self.task,
            pct(self.success_rate),
            self.successes,
            self.episodes,
            pct(self.success_ci95.0),
            pct(self.success_ci95.1),
            self.grasped,
            self.episodes,
            self.failed_grasps,
            self.closing_places,
            self.placements,
            self.mean_episode_length,
            self.mean_success_length.map_or("none".into(), |l| format!("{l:.1}")),
            self.demos,
            self.seed,
            self.train_steps,
            self.final_loss,
            self.train_seconds,
            self.generate_seconds,
            self.eval_seconds,
            1000.0 * self.chunk_latency_seconds,
            1000.0 * self.batched_call_seconds,
            self.batched_call_size,
            self.parameters,
            self.repaired_rotations,
            self.wall_seconds,
        );
        s.push_str(
            "## Success over training\n\n| step | success | grasped a cube |\n|---|---|---|\n",
        );
        for e in &self.evaluations {
            s.push_str(&format!(
                "| {} | {}/{} | {}/{} |\n",
                e.step, e.successes, e.episodes, e.grasped, e.episodes
            ));
        }
        if self.evaluations.is_empty() {
            s.push_str("\n![loss](loss.png)\n");
        } else {
            s.push_str("\n![loss](loss.png) ![success](success.png)\n\n![rollout](rollout.gif)\n");
        }
        s
    }

    /// The report of a run on a demonstration file: what it trained on and the fit, with no
    /// closed-loop figures.
    fn dataset_markdown(&self, d: &crate::config::DatasetSource) -> String {
        format!(
            "# {} trained on {} ({})\n\n| | |\n|---|---|\n\
             | demonstrations | {} train ({} steps), {} valid, from {} |\n\
             | closed-loop evaluation | none ran: {} is not built in; serve the checkpoint (`mimicgen_policy serve`) and evaluate it in its simulator (for robosuite: `examples/mimicgen_policy/robosuite/evaluate.py`) |\n\
             | seed | {} |\n\
             | training | {} steps, final loss {:.4}, {:.1} s |\n\
             | latency per action chunk (batch 1) | {:.1} ms |\n\
             | parameters | {} |\n\
             | wall time | {:.1} s |\n\n![loss](loss.png)\n",
            self.method,
            d.path.display(),
            d.env_name,
            d.train_demos,
            d.train_steps,
            d.valid_demos,
            d.path.display(),
            d.env_name,
            self.seed,
            self.train_steps,
            self.final_loss,
            self.train_seconds,
            1000.0 * self.chunk_latency_seconds,
            self.parameters,
            self.wall_seconds,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::GraspMiss;

    #[test]
    fn wilson_interval_matches_the_closed_form() {
        // 40/50: centre (0.8 + z^2/100) / (1 + z^2/50), known bounds 0.6696, 0.8876.
        let (lo, hi) = wilson_95(40, 50);
        assert!((lo - 0.6696).abs() < 1e-3 && (hi - 0.8876).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson_95(0, 50);
        assert!(lo == 0.0 && (hi - 0.0713).abs() < 1e-3, "{hi}");
        assert!((wilson_95(50, 50).1 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn failed_grasps_count_each_failed_test() {
        let m = |off_centre, misaligned, wrong_height| Closing {
            offset: [0.0, 0.0],
            moved: 0.0,
            miss: Some(GraspMiss { off_centre, misaligned, wrong_height }),
        };
        let held = Closing { offset: [0.0, 0.0], moved: 0.0, miss: None };
        let f = FailedGrasps::count(&[
            m(true, false, false),
            held,
            m(true, true, false),
            m(false, false, true),
        ]);
        assert_eq!(f, FailedGrasps { closings: 3, off_centre: 2, misaligned: 1, wrong_height: 1 });
        assert_eq!(f.to_string(), "3 (off centre 2, misaligned 1, wrong height 1)");
    }

    #[test]
    fn closing_places_take_medians_of_held_and_off_centre_closings() {
        let c = |x: f64, y: f64, moved: f64, miss: Option<GraspMiss>| Closing {
            offset: [x, y],
            moved,
            miss,
        };
        let off = Some(GraspMiss { off_centre: true, ..GraspMiss::default() });
        let tilted = Some(GraspMiss { misaligned: true, ..GraspMiss::default() });
        let p = ClosingPlaces::of(&[
            c(0.002, -0.001, 0.004, None),
            c(-0.004, 0.003, 0.0, None),
            c(0.001, 0.0, 0.01, None),
            c(-0.03, 0.002, 0.02, off),
            c(0.0, 0.0, 0.0, tilted),
        ]);
        let held = p.held.clone().unwrap();
        assert_eq!(held.closings, 3);
        for (got, want) in [
            (held.abs_offset_mm[0], 2.0),
            (held.abs_offset_mm[1], 1.0),
            (held.signed_offset_mm[0], 1.0),
            (held.signed_offset_mm[1], 0.0),
            (held.moved_mm, 4.0),
        ] {
            assert!((got - want).abs() < 1e-9, "{held:?}");
        }
        let off_centre = p.off_centre.clone().unwrap();
        assert_eq!((off_centre.closings, off_centre.signed_offset_mm[0]), (1, -30.0));
        assert_eq!(
            p.to_string(),
            "held 3: 2.0 / 1.0 mm along / across the fingers (signed +1.0 / +0.0), moved 4.0 mm; \
             off centre 1: 30.0 / 2.0 mm along / across the fingers (signed -30.0 / +2.0), moved \
             20.0 mm"
        );
        assert_eq!(ClosingPlaces::of(&[]).to_string(), "held 0; off centre 0");
    }

    #[test]
    fn placements_count_releases_on_and_beside_the_target_and_wrong_picks() {
        let task = Task { kind: crate::sim::TaskKind::Stack, level: crate::sim::Level::D1 };
        let r = |cube, target_offset, on_target, carried| Release {
            cube,
            target_offset,
            on_target,
            carried,
            held_steps: 5,
        };
        let p = Placements::count(
            &task,
            &[0, 1, 0, 0],
            &[
                r(0, Some(0.01), true, 0.2),
                r(0, Some(0.04), false, 0.01),
                r(0, Some(0.03), false, 0.15),
                r(1, None, false, 0.0),
            ],
        );
        assert_eq!(
            p,
            Placements {
                wrong_picks: 1,
                releases: 4,
                on_target: 1,
                beside: 2,
                median_miss_cm: Some(4.0),
                put_back: 2,
            }
        );
        assert_eq!(
            p.to_string(),
            "4 releases, 1 on the target, 2 within 2 cm of where it was grasped, 2 beside it (median 4.0 cm from its centre); 1 grasps of a cube the task does not move"
        );
        assert_eq!(Placements::count(&task, &[], &[]).median_miss_cm, None);
    }
}
