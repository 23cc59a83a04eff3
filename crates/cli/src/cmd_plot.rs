//! `trmrl plot`: learning curves of several runs, grouped by algorithm, median over seeds
//! with the interquartile band.
//!
//! ```text
//! trmrl plot runs/trmrl-s0 runs/trmrl-s1 runs/pearl-s0 runs/pearl-s1 --out curves.png
//! trmrl plot runs/* --out prior.png --y prior --title "walker, z from the prior"
//! ```
//!
//! Runs are grouped by `algo` (and by family, preset and any other setting of `config.toml`
//! but seed and budget when the runs of one algorithm differ in those, which then appear in the
//! legend as `key=value`; a key an older file lacks counts as its default). Within a group, curves are put on the union of their evaluation
//! points (from the latest first evaluation to the earliest last one) by linear interpolation;
//! the line is the median over runs, the band the 25% to 75% quantiles (no band for a single
//! run). A table per group follows: runs, last environment sample, median final value.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use plotters::style::RGBColor;

use crate::plot::{BandPlot, BandSeries};
use trmrl_experiments::runs::{self, Group, Metric, short};

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Run directories (written by `trmrl train`).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// The picture to write (PNG).
    #[arg(long)]
    pub out: PathBuf,
    /// Title above the plot (default: family, metric and seeds).
    #[arg(long)]
    pub title: Option<String>,
    /// The curve: test return after adaptation, test return with `z` from the prior, or the
    /// training episodes' return.
    #[arg(long, value_enum, default_value = "test")]
    pub y: Metric,
    /// Logarithmic sample axis, so that off-policy (400k) and on-policy (millions) curves
    /// both read.
    #[arg(long)]
    pub log_x: bool,
}

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 90, 200),
    RGBColor(220, 110, 20),
    RGBColor(40, 150, 60),
    RGBColor(200, 40, 40),
    RGBColor(130, 80, 180),
    RGBColor(120, 80, 60),
    RGBColor(210, 90, 170),
    RGBColor(90, 90, 90),
];

/// The default title: the families, the metric and what the line and band are.
pub fn default_title(groups: &[Group], metric: Metric) -> String {
    let envs = runs::distinct(groups.iter().flat_map(|g| &g.runs).map(|r| r.env.as_str()));
    format!("{}: {}", envs.join(", "), metric.describe())
}

/// Draws `groups` into `out` (900 x 560 PNG): one median line with its interquartile band per
/// group, against environment samples.
pub fn draw(
    groups: &[Group],
    metric: Metric,
    title: &str,
    log_x: bool,
    out: &std::path::Path,
) -> Result<()> {
    draw_panels(groups, &[], metric, title, log_x, out)
}

/// As [`draw`], with the figure split into `panels` side by side, each showing the groups
/// whose algorithm it lists (empty: one panel of all). A group keeps its colour in every
/// panel.
pub fn draw_panels(
    groups: &[Group],
    panels: &[Vec<String>],
    metric: Metric,
    title: &str,
    log_x: bool,
    out: &std::path::Path,
) -> Result<()> {
    let mut series = vec![];
    for (k, g) in groups.iter().enumerate() {
        let curves: Vec<&runs::Curve> = g.runs.iter().map(|r| r.curve(metric)).collect();
        if let Some(r) = g.runs.iter().find(|r| r.curve(metric).is_empty()) {
            bail!(
                "{} has no {} values in its progress.csv",
                r.dir.display(),
                metric.describe()
            );
        }
        let agg = runs::aggregate(&curves);
        let n = g.runs.len();
        series.push(BandSeries {
            label: format!(
                "{} ({n} {})",
                g.label,
                if n == 1 { "seed" } else { "seeds" }
            ),
            color: COLORS[k % COLORS.len()],
            dashed: false,
            x: agg.x,
            median: agg.median,
            lo: agg.lo,
            hi: agg.hi,
        });
    }
    let plot = |title: String, series: Vec<BandSeries>| BandPlot {
        title,
        x_label: "environment samples".into(),
        y_label: metric.describe().into(),
        log_y: false,
        log_x,
        note: Some("line: median over seeds; band: 25% to 75% over seeds".into()),
        series,
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    if panels.is_empty() {
        return plot(title.to_string(), series).save(out, 900, 560);
    }
    let mut plots = vec![];
    for panel in panels {
        let chosen: Vec<BandSeries> = groups
            .iter()
            .zip(&series)
            .filter(|(g, _)| panel.contains(&g.algo))
            .map(|(_, s)| s.clone())
            .collect();
        // A panel whose algorithms have no evaluation yet is left out of a partial figure.
        if !chosen.is_empty() {
            plots.push(plot(format!("{title}: {}", panel.join(", ")), chosen));
        }
    }
    if plots.is_empty() {
        bail!(
            "no algorithm of `panels` has an evaluation yet; list one that has, or remove `panels`"
        );
    }
    crate::plot::save_row(&plots, out, 900, 560)
}

/// The per-group table (markdown).
pub fn table(groups: &[Group], metric: Metric) -> String {
    let mut out = format!(
        "| group | runs | finished | last samples | median final {} |\n|---|---:|---:|---:|---:|\n",
        metric.describe()
    );
    for g in groups {
        let s = runs::group_stats(g, metric);
        let last = if s.last_x.0 == s.last_x.1 {
            short(s.last_x.0)
        } else {
            format!("{} to {}", short(s.last_x.0), short(s.last_x.1))
        };
        out.push_str(&format!(
            "| {} | {} | {} | {last} | {} |\n",
            s.label,
            s.runs,
            s.finished,
            short(s.median_final)
        ));
    }
    out
}

pub fn run(args: PlotArgs) -> Result<()> {
    let runs = args
        .dirs
        .iter()
        .map(|d| runs::read_run(d))
        .collect::<Result<Vec<_>>>()?;
    let groups = runs::group_runs(runs);
    for g in &groups {
        for (i, r) in g.runs.iter().enumerate() {
            if let Some(o) = g.runs[..i]
                .iter()
                .find(|o| o.seed.is_some() && o.seed == r.seed)
            {
                eprintln!(
                    "warning: {} and {} are both {} seed {}",
                    o.dir.display(),
                    r.dir.display(),
                    g.label,
                    r.seed.unwrap_or_default()
                );
            }
        }
    }
    let title = args
        .title
        .clone()
        .unwrap_or_else(|| default_title(&groups, args.y));
    draw(&groups, args.y, &title, args.log_x, &args.out)?;
    print!("{}", table(&groups, args.y));
    println!("wrote {}", args.out.display());
    Ok(())
}
