//! `scenario`: the paper's figures and the friction-mismatch study.

use super::CliError;
use crate::scenario::{self, Context};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ScenarioArgs {
    /// The scenario (see --list).
    #[arg(required_unless_present = "list")]
    pub name: Option<String>,
    /// Name every scenario with one line each.
    #[arg(long, exclusive = true)]
    pub list: bool,
    /// Directory for the CSVs, SVG figures and summary.json (created if missing).
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Seed of the sensor noise (and of each Monte Carlo replicate): same seed, same files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated time per run, s (default: the scenario's, 100 s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Also write each run's sample log under OUT/log/, in the CSV that `detect` reads
    /// (mismatch-sweep: about 1.5 MB per 100 s run).
    #[arg(long)]
    pub log: bool,
    /// mismatch-sweep: Monte Carlo replicates of each cell (default 12, 1,080 runs).
    #[arg(long)]
    pub replicates: Option<usize>,
    /// mismatch-sweep: worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
}

pub fn scenario(a: &ScenarioArgs) -> Result<(), CliError> {
    if a.list {
        for s in scenario::ALL {
            println!("{:<18} {:<10} {}", s.name, s.paper, s.about);
        }
        return Ok(());
    }
    let name = a
        .name
        .as_deref()
        .expect("clap requires a name without --list");
    let out = a.out.clone().expect("clap requires --out without --list");
    let found = scenario::find(name)?;
    if found.name != "mismatch-sweep" && (a.replicates.is_some() || a.jobs.is_some()) {
        return Err(CliError::Usage(
            "--replicates and --jobs apply to mismatch-sweep only".into(),
        ));
    }
    if a.replicates == Some(0) || a.jobs == Some(0) {
        return Err(CliError::Usage(
            "--replicates and --jobs must be at least 1".into(),
        ));
    }
    let mut ctx = Context::new(out, a.seed, a.duration.unwrap_or(found.default_duration));
    ctx.log = a.log;
    ctx.progress = true;
    ctx.replicates = a.replicates;
    ctx.jobs = a.jobs;
    let summary = scenario::run(found, &ctx)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&summary).expect("a summary is plain JSON")
    );
    let r = &summary["results"];
    if let Some(wall) = r["timing"]["wall_s"].as_f64() {
        eprintln!(
            "{name}: {} runs of {} s through {} detectors each ({} detector runs) in {wall:.1} s: {:.1} runs/s on {} threads",
            r["runs"],
            ctx.duration,
            r["detectors_per_run"],
            r["detector_runs"],
            r["timing"]["runs_per_s"].as_f64().unwrap_or(f64::NAN),
            r["timing"]["threads"],
        );
    }
    eprintln!(
        "{}: wrote {} files and summary.json to {}",
        name,
        summary["files"].as_array().map_or(0, Vec::len),
        ctx.out.display()
    );
    Ok(())
}
