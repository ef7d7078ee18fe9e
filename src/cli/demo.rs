//! `demo`: the paper's swarm scenario through one detector per vehicle, offline.

use crate::detector::{Detector, DetectorConfig, Transition};
use crate::dynamics::FaultProfile;
use crate::evaluate;
use crate::swarm::paper_swarm;
use clap::Args;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Simulated duration, s.
    #[arg(long, default_value_t = 80.0)]
    pub duration: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn demo(a: &DemoArgs) -> Result<(), String> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err("--duration must be positive".into());
    }
    println!(
        "Paper swarm scenario: 5 UGVs in a triangle formation; actuator 2 of ugv2 and actuator 3 of ugv5 fail at 50 s.\n"
    );
    let mut rows = Vec::new();
    let mut all_agree = true;
    for m in paper_swarm(a.duration, a.seed) {
        let mut det = Detector::new(m.sim.plant, DetectorConfig::default())?;
        let injected = m.sim.faults.first().map(|f| (f.actuator, f.onset));
        let magnitude = m.sim.faults.first().map(|f| match f.profile {
            FaultProfile::Bias { magnitude } => magnitude,
            _ => f64::NAN,
        });
        let out = evaluate::run(m.sim.clone(), &mut det);
        for e in out.events.iter() {
            let what = match e.kind.actuator() {
                Some(j) => format!("{} on actuator {j}", e.kind.name()),
                None => e.kind.name().to_string(),
            };
            let verb = if e.transition == Transition::Raised {
                "RAISED "
            } else {
                "cleared"
            };
            println!("  t = {:7.2} s  {:5}  {verb}  {what}", e.t, m.name);
        }
        let verdict = out.verdict(injected, 2.0);
        let agrees = matches!(
            verdict,
            evaluate::Verdict::Quiet | evaluate::Verdict::Isolated { .. }
        ) && (injected.is_some()
            == matches!(verdict, evaluate::Verdict::Isolated { .. })
            || a.duration < 50.0);
        all_agree &= agrees;
        rows.push((m.name, injected, magnitude, out, verdict));
    }
    println!("\n| vehicle | injected | raised | delay s | verdict |");
    println!("|---|---|---|---|---|");
    for (name, injected, magnitude, out, verdict) in &rows {
        let inj = match (injected, magnitude) {
            (Some((j, t)), Some(m)) => format!("actuator {j} @ {t} s ({m} N·m)"),
            _ => "-".into(),
        };
        let raised: Vec<String> = out
            .raised()
            .map(|e| {
                format!(
                    "{} {} @ {:.2}",
                    e.kind.name(),
                    e.kind.actuator().map_or("-".into(), |j| j.to_string()),
                    e.t
                )
            })
            .collect();
        let (delay, verdict) = match verdict {
            evaluate::Verdict::Isolated { delay } => {
                (format!("{delay:.2}"), "isolated".to_string())
            }
            evaluate::Verdict::Quiet => ("-".into(), "quiet".into()),
            evaluate::Verdict::Missed => ("-".into(), "MISSED".into()),
            evaluate::Verdict::FalseAlarm { kind, t } => {
                ("-".into(), format!("FALSE ALARM {} at {t:.2}", kind.name()))
            }
        };
        println!(
            "| {name} | {inj} | {} | {delay} | {verdict} |",
            if raised.is_empty() {
                "-".into()
            } else {
                raised.join(", ")
            }
        );
    }
    if all_agree {
        Ok(())
    } else {
        Err("the alarms raised disagree with the faults injected".into())
    }
}
