//! The held-out evaluations of a comparison's runs, gathered: `trmrl eval DIR` writes
//! `DIR/eval-test.json` (each episode's mean return over the test tasks, paired differences
//! by task against other runs, and the environment's measures against their targets), and
//! `trmrl compare --plot-only` reads those files back into `heldout.csv` (one row per run)
//! and a table of medians over seeds per algorithm.
//!
//! The training-time curves in `progress.csv` evaluate each run from its own seed's resets;
//! these files come from one `--seed` for every run (`scripts/eval-finished.sh` uses 1), so
//! runs of different algorithms are scored on the same resets of the same tasks and can be
//! paired by task.

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::Value;

use crate::runs::{self, Group};

/// A paired difference over tasks: `mean ± se`, higher on `better` of `n` tasks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Paired {
    pub mean: f64,
    pub se: f64,
    pub better: usize,
    pub n: usize,
}

/// One measure of the environment (the walker's `speed`) in the last adapted episode.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasureLast {
    pub name: String,
    /// Mean over the test tasks of the measure's mean over the last adapted episode.
    pub mean: f64,
    /// Least-squares slope of the measure on the task's target (`target_<name>`), where the
    /// family varies one: 1 follows the target, 0 is one value for every task.
    pub slope: Option<f64>,
    /// Mean absolute distance to the target.
    pub miss: Option<f64>,
}

/// What one run's `eval-test.json` says.
#[derive(Clone, Debug, PartialEq)]
pub struct HeldOut {
    /// The test tasks evaluated and the `--seed` of their resets (`None` in files written
    /// before the seed was recorded).
    pub tasks: Option<usize>,
    pub seed: Option<u64>,
    /// Samples the evaluated checkpoint was trained on.
    pub env_steps: f64,
    /// Mean return over the test tasks of each episode of the meta-test (the first from the
    /// prior, each later one adapted to the earlier ones).
    pub episodes: Vec<f64>,
    /// The last episode with the latent held at the prior's mean (`trmrl eval`'s `z = 0`
    /// column: for the SAC references the same as the last episode, for the recurrent
    /// agents the trial with its memory reset every step); `None` where the file lacks it.
    pub zero_latent: Option<f64>,
    pub random: Option<f64>,
    /// Last episode minus the first, paired by task.
    pub gain: Option<Paired>,
    /// Last episode minus another run's last episode, paired by task: the other run's
    /// directory name (`sac-multitask-s0`) and the difference.
    pub against: Vec<(String, Paired)>,
    pub measures: Vec<MeasureLast>,
}

impl HeldOut {
    pub fn last(&self) -> f64 {
        self.episodes.last().copied().unwrap_or(f64::NAN)
    }

    pub fn mean_of_episodes(&self) -> f64 {
        self.episodes.iter().sum::<f64>() / self.episodes.len() as f64
    }

    /// The paired difference against the run in the directory called `name`.
    pub fn against(&self, name: &str) -> Option<Paired> {
        self.against.iter().find(|(n, _)| n == name).map(|a| a.1)
    }
}

fn number(v: &Value, path: &[&str]) -> Option<f64> {
    path.iter().try_fold(v, |v, k| v.get(k))?.as_f64()
}

fn paired(v: Option<&Value>) -> Option<Paired> {
    let v = v?;
    Some(Paired {
        mean: number(v, &["mean"])?,
        // One task has no standard error (NaN, which JSON writes as null).
        se: number(v, &["se"]).unwrap_or(f64::NAN),
        better: number(v, &["better"])? as usize,
        n: number(v, &["n"])? as usize,
    })
}

/// Reads `eval-test.json` as `trmrl eval` writes it. Fields that older files lack (paired
/// differences, measures) come back empty.
pub fn parse_eval(text: &str) -> Result<HeldOut> {
    let v: Value = serde_json::from_str(text).context("not JSON")?;
    let episodes: Vec<f64> = v
        .get("adapted_mean_per_episode")
        .and_then(Value::as_array)
        .context("no adapted_mean_per_episode")?
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect();
    anyhow::ensure!(!episodes.is_empty(), "adapted_mean_per_episode is empty");
    let against = (v
        .get("against")
        .and_then(Value::as_array)
        .into_iter()
        .flatten())
    .filter_map(|a| {
        let run = a.get("run")?.as_str()?;
        let name = Path::new(run).file_name()?.to_string_lossy().into_owned();
        Some((name, paired(a.get("last_minus_other"))?))
    })
    .collect();
    let measures = (v
        .get("measures")
        .and_then(Value::as_object)
        .into_iter()
        .flatten())
    .filter_map(|(name, m)| {
        let adapted = m.get("adapted")?;
        let mean = adapted
            .get("mean_per_episode")?
            .as_array()?
            .last()?
            .as_f64()?;
        let tracking = adapted
            .get("tracking")
            .and_then(Value::as_array)
            .and_then(|t| t.last());
        let of = |k: &str| tracking.and_then(|t| t.get(k)).and_then(Value::as_f64);
        Some(MeasureLast {
            name: name.clone(),
            mean,
            slope: of("slope"),
            miss: of("miss"),
        })
    })
    .collect();
    Ok(HeldOut {
        tasks: number(&v, &["tasks"]).map(|t| t as usize),
        seed: number(&v, &["seed"]).map(|s| s as u64),
        env_steps: number(&v, &["env_steps_trained"]).unwrap_or(f64::NAN),
        episodes,
        zero_latent: number(&v, &["zero_latent_last", "mean"]),
        random: number(&v, &["random_last", "mean"]),
        gain: paired(v.get("last_minus_first")),
        against,
        measures,
    })
}

/// `dir/eval-test.json`, if the run has been evaluated.
pub fn read_eval(dir: &Path) -> Result<Option<HeldOut>> {
    let path = dir.join("eval-test.json");
    if !path.exists() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    parse_eval(&text)
        .map(Some)
        .with_context(|| format!("reading {}", path.display()))
}

/// A run with its held-out evaluation, in the order of the comparison's groups.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    /// The group's label (the algorithm, with the settings that tell its variants apart).
    pub label: String,
    pub algo: String,
    pub seed: Option<u64>,
    pub eval: HeldOut,
}

/// Every run of `groups` that has a readable `eval-test.json`, and a one-line note for each
/// file that could not be read (skipped, so that one broken file does not hide the others).
pub fn gather(groups: &[Group]) -> (Vec<Evaluated>, Vec<String>) {
    let (mut out, mut skipped) = (vec![], vec![]);
    for g in groups {
        for r in &g.runs {
            match read_eval(&r.dir) {
                Ok(Some(eval)) => out.push(Evaluated {
                    label: g.label.clone(),
                    algo: g.algo.clone(),
                    seed: r.seed,
                    eval,
                }),
                Ok(None) => {}
                Err(e) => skipped.push(format!("{e:#}")),
            }
        }
    }
    (out, skipped)
}

/// The directory name of `algo`'s run of `seed` in a comparison (`sac-multitask-s0`).
fn job_name(algo: &str, seed: Option<u64>) -> Option<String> {
    seed.map(|s| format!("{algo}-s{s}"))
}

fn cell(v: Option<f64>) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v}"),
        _ => String::new(),
    }
}

/// The measures' names over all runs, in order of first appearance.
fn measure_names(runs: &[Evaluated]) -> Vec<&str> {
    runs::distinct(
        runs.iter()
            .flat_map(|r| &r.eval.measures)
            .map(|m| m.name.as_str()),
    )
}

/// `heldout.csv`: one row per evaluated run. Columns: `algo, seed, env_steps`, the mean
/// return of each episode (`episode_1 ..`), their mean, `zero_latent`, `random`, the paired
/// gain of the last episode over the first (`gain`, `gain_se`), the last episode minus the
/// same seed's run of each of `others` (`minus_<algo>`, `_se`, `_better`, `_n`; blank where
/// the run was not evaluated against it), and per measure its last-episode mean, slope on
/// the target and miss.
pub fn heldout_csv(runs: &[Evaluated], others: &[&str]) -> String {
    let episodes = runs
        .iter()
        .map(|r| r.eval.episodes.len())
        .max()
        .unwrap_or(0);
    let measures = measure_names(runs);
    let mut head: Vec<String> = ["algo", "seed", "env_steps", "tasks", "eval_seed"]
        .map(String::from)
        .to_vec();
    head.extend((1..=episodes).map(|e| format!("episode_{e}")));
    head.extend(
        [
            "mean_of_episodes",
            "zero_latent",
            "random",
            "gain",
            "gain_se",
        ]
        .map(String::from),
    );
    for o in others {
        for suffix in ["", "_se", "_better", "_n"] {
            head.push(format!("minus_{o}{suffix}"));
        }
    }
    for m in &measures {
        head.extend([m.to_string(), format!("{m}_slope"), format!("{m}_miss")]);
    }
    let mut out = head.join(",") + "\n";
    for r in runs {
        let e = &r.eval;
        let mut f = vec![
            crate::comparison::text_cell(&r.label),
            r.seed.map(|s| s.to_string()).unwrap_or_default(),
            cell(Some(e.env_steps)),
            e.tasks.map(|t| t.to_string()).unwrap_or_default(),
            e.seed.map(|s| s.to_string()).unwrap_or_default(),
        ];
        f.extend((0..episodes).map(|i| cell(e.episodes.get(i).copied())));
        f.push(cell(Some(e.mean_of_episodes())));
        f.push(cell(e.zero_latent));
        f.push(cell(e.random));
        f.push(cell(e.gain.map(|g| g.mean)));
        f.push(cell(e.gain.map(|g| g.se)));
        for o in others {
            let p = job_name(o, r.seed).and_then(|n| e.against(&n));
            f.push(cell(p.map(|p| p.mean)));
            f.push(cell(p.map(|p| p.se)));
            f.push(p.map(|p| p.better.to_string()).unwrap_or_default());
            f.push(p.map(|p| p.n.to_string()).unwrap_or_default());
        }
        for name in &measures {
            let m = e.measures.iter().find(|m| m.name == *name);
            f.push(cell(m.map(|m| m.mean)));
            f.push(cell(m.and_then(|m| m.slope)));
            f.push(cell(m.and_then(|m| m.miss)));
        }
        out.push_str(&(f.join(",") + "\n"));
    }
    out
}

/// The Markdown table of medians over each algorithm's evaluated runs: the last episode
/// (with its interquartile range), every episode, the gain over the first episode, the
/// paired difference to the same seed's `baseline` run, and each measure's slope on its
/// target in the last episode.
pub fn heldout_table(runs: &[Evaluated], baseline: Option<&str>) -> String {
    let measures = measure_names(runs);
    let mut out = String::from(
        "| algo | runs evaluated | last episode, median (IQR) | episodes 1 -> E (medians) | last minus first |",
    );
    if let Some(b) = baseline {
        out.push_str(&format!(" last minus {b}, same seed |"));
    }
    for m in &measures {
        out.push_str(&format!(" {m} slope on target |"));
    }
    out.push_str("\n|---|---:|---:|---|---:|");
    out.push_str(&"---:|".repeat(usize::from(baseline.is_some()) + measures.len()));
    out.push('\n');
    let labels = runs::distinct(runs.iter().map(|r| r.label.as_str()));
    let med = |v: Vec<f64>| {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        runs::short(runs::median(&v))
    };
    for label in labels {
        let own: Vec<&Evaluated> = runs.iter().filter(|r| r.label == label).collect();
        let rs: Vec<&HeldOut> = own.iter().map(|r| &r.eval).collect();
        let last: Vec<f64> = (rs.iter().map(|e| e.last()))
            .filter(|x| x.is_finite())
            .collect();
        let n_ep = rs.iter().map(|e| e.episodes.len()).max().unwrap_or(0);
        let per_episode: Vec<String> = (0..n_ep)
            .map(|i| {
                med(rs
                    .iter()
                    .filter_map(|e| e.episodes.get(i).copied())
                    .collect())
            })
            .collect();
        out.push_str(&format!(
            "| {label} | {} | {} ({} to {}) | {} | {} |",
            rs.len(),
            runs::short(runs::median(&last)),
            runs::short(runs::quantile(&last, 0.25)),
            runs::short(runs::quantile(&last, 0.75)),
            per_episode.join(" -> "),
            med(rs.iter().filter_map(|e| e.gain.map(|g| g.mean)).collect()),
        ));
        if let Some(b) = baseline {
            let d: Vec<f64> = own
                .iter()
                .filter_map(|r| job_name(b, r.seed).and_then(|n| r.eval.against(&n)))
                .map(|p| p.mean)
                .collect();
            let shown = if label == b {
                "0".to_string()
            } else if d.is_empty() {
                "-".to_string()
            } else {
                let seeds = if d.len() == 1 { "seed" } else { "seeds" };
                let n = d.len();
                format!("{} ({n} {seeds})", med(d))
            };
            out.push_str(&format!(" {shown} |"));
        }
        for name in &measures {
            let slopes = (rs.iter())
                .filter_map(|e| e.measures.iter().find(|m| m.name == *name))
                .filter_map(|m| m.slope)
                .collect();
            out.push_str(&format!(" {} |", med(slopes)));
        }
        out.push('\n');
    }
    // Files written before the seed was recorded lack it: only known values that differ count.
    let differ = |v: Vec<Option<u64>>| {
        let known: Vec<u64> = v.into_iter().flatten().collect();
        known.iter().any(|x| *x != known[0])
    };
    let tasks = runs
        .iter()
        .map(|r| r.eval.tasks.map(|t| t as u64))
        .collect();
    if differ(tasks) || differ(runs.iter().map(|r| r.eval.seed).collect()) {
        out.push_str(
            "\nNote: the runs were not all evaluated on the same tasks with the same --seed \
             (columns tasks and eval_seed of heldout.csv); their pairs and medians do not \
             compare like for like.\n",
        );
    }
    out.push_str(
        "\nFrom each run's eval-test.json (`trmrl eval DIR --seed 1 --against ...`, as \
         scripts/eval-finished.sh runs it): mean returns over the held-out tasks; differences \
         paired by task, the median over seeds of each seed's mean difference.\n",
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const EVAL: &str = r#"{
      "adapted_mean_per_episode": [22.0, 36.0, 49.0],
      "env_steps_trained": 402000, "tasks": 30, "seed": 1,
      "zero_latent_last": {"mean": 24.5, "n": 30},
      "random_last": {"mean": 9.1, "n": 30},
      "last_minus_first": {"better": 26, "mean": 27.0, "n": 30, "se": 5.0},
      "against": [
        {"run": "runs/walker-speed/sac-multitask-s0",
         "last_minus_other": {"better": 13, "mean": -11.0, "n": 30, "se": 7.7},
         "mean_minus_other": {"better": 6, "mean": -26.0, "n": 30, "se": 6.5}}
      ],
      "measures": {"speed": {"adapted": {"mean_per_episode": [0.1, 0.25, 0.41],
        "tracking": [{"slope": -0.03, "miss": 0.97, "corr": 0.0, "n": 30},
                     {"slope": 0.36, "miss": 0.67, "corr": 0.34, "n": 30}]}}}
    }"#;

    #[test]
    fn an_eval_file_reads_back_with_its_pairs_and_measures() {
        let e = parse_eval(EVAL).unwrap();
        assert_eq!(e.episodes, vec![22.0, 36.0, 49.0]);
        assert_eq!(e.last(), 49.0);
        assert!((e.mean_of_episodes() - 35.666).abs() < 1e-2);
        assert_eq!(e.zero_latent, Some(24.5));
        assert_eq!((e.tasks, e.seed), (Some(30), Some(1)));
        assert_eq!(e.gain.unwrap().better, 26);
        let p = e.against("sac-multitask-s0").unwrap();
        assert_eq!((p.mean, p.se, p.better, p.n), (-11.0, 7.7, 13, 30));
        assert!(e.against("sac-multitask-s1").is_none());
        assert_eq!(e.measures.len(), 1);
        assert_eq!(e.measures[0].mean, 0.41);
        assert_eq!(e.measures[0].slope, Some(0.36));
        assert_eq!(e.measures[0].miss, Some(0.67));
        // An older file, without pairs or measures, still reads; a broken one does not.
        let old =
            parse_eval(r#"{"adapted_mean_per_episode": [1.0, 2.0], "random_last": {"mean": 0.5}}"#)
                .unwrap();
        assert!(old.gain.is_none() && old.against.is_empty() && old.measures.is_empty());
        assert_eq!((old.tasks, old.seed), (None, None));
        // One task: no standard error (null), the pair still reads.
        let one = parse_eval(
            r#"{"adapted_mean_per_episode": [1.0], "last_minus_first": {"mean": 0.0, "se": null, "better": 0, "n": 1}}"#,
        )
        .unwrap();
        assert!(one.gain.unwrap().se.is_nan());
        assert!(parse_eval(r#"{"adapted_mean_per_episode": []}"#).is_err());
        assert!(parse_eval("{").is_err());
    }

    fn evaluated(algo: &str, seed: u64, last: f64, vs_baseline: Option<f64>) -> Evaluated {
        let mut eval = parse_eval(EVAL).unwrap();
        eval.episodes[2] = last;
        eval.against.clear();
        if let Some(d) = vs_baseline {
            let p = Paired {
                mean: d,
                se: 1.0,
                better: 20,
                n: 30,
            };
            eval.against.push((format!("sac-multitask-s{seed}"), p));
        }
        Evaluated {
            label: algo.into(),
            algo: algo.into(),
            seed: Some(seed),
            eval,
        }
    }

    /// The CSV has a row per run with the pairs of its own seed only; the table gives the
    /// medians over each algorithm's seeds, `0` for the baseline itself.
    #[test]
    fn heldout_rows_pair_each_run_with_its_own_seeds_baseline() {
        let runs = vec![
            evaluated("sac-multitask", 0, 60.0, None),
            evaluated("trmrl", 0, 49.0, Some(-11.0)),
            evaluated("trmrl", 1, 70.0, Some(4.0)),
            evaluated("trmrl", 2, 55.0, Some(-2.0)),
        ];
        let csv = heldout_csv(&runs, &["sac-multitask", "sac-oracle"]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 5);
        let head: Vec<&str> = lines[0].split(',').collect();
        assert_eq!(
            &head[..6],
            &[
                "algo",
                "seed",
                "env_steps",
                "tasks",
                "eval_seed",
                "episode_1"
            ]
        );
        let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
        let row: Vec<&str> = lines[3].split(',').collect();
        assert_eq!(&row[..5], &["trmrl", "1", "402000", "30", "1"]);
        assert_eq!(row[col("episode_3")], "70");
        assert_eq!(row[col("minus_sac-multitask")], "4");
        assert_eq!(row[col("minus_sac-multitask_better")], "20");
        assert_eq!(row[col("minus_sac-oracle")], "");
        assert_eq!(row[col("speed_slope")], "0.36");
        let table = heldout_table(&runs, Some("sac-multitask"));
        let trmrl = table.lines().find(|l| l.starts_with("| trmrl |")).unwrap();
        assert!(trmrl.contains("| 3 | 55 (52 to 62.5) |"), "{trmrl}");
        assert!(trmrl.contains("| -2 (3 seeds) |"), "{trmrl}");
        let base = table
            .lines()
            .find(|l| l.starts_with("| sac-multitask |"))
            .unwrap();
        assert!(
            base.contains("| 60 (60 to 60) |") && base.contains("| 0 |"),
            "{base}"
        );
        // Runs evaluated on other tasks or seeds are flagged; a file without a seed is not.
        assert!(!table.contains("not all evaluated"));
        let mut mixed = runs.clone();
        mixed[1].eval.seed = None;
        assert!(!heldout_table(&mixed, None).contains("not all evaluated"));
        mixed[2].eval.tasks = Some(5);
        assert!(heldout_table(&mixed, None).contains("not all evaluated on the same tasks"));
    }
}
