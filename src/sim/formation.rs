//! Formations of simulated vehicles: the paper's swarm scenario (section 4.2) and its kin.

use crate::dynamics::ActuatorFault;
use crate::sim::SimConfig;
use crate::sim::trajectory::{Heading, Path, Trajectory};

/// One simulated member of a formation.
#[derive(Debug, Clone)]
pub struct Member {
    pub name: String,
    pub sim: SimConfig,
}

/// Offsets (m) of `n` vehicles in a triangle: a leader, then rows of two, three, ... behind it.
pub fn triangle(n: usize, spacing: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(n);
    let mut row = 0usize;
    while out.len() < n {
        for k in 0..=row {
            if out.len() == n {
                break;
            }
            let y = (k as f64 - row as f64 / 2.0) * spacing;
            out.push([-(row as f64) * spacing, y]);
        }
        row += 1;
    }
    out
}

/// Formation shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "tools", derive(clap::ValueEnum))]
pub enum Formation {
    Triangle,
    Line,
    Grid,
}

/// Offsets (m) of `n` vehicles in a formation with the given spacing.
pub fn offsets(formation: Formation, n: usize, spacing: f64) -> Vec<[f64; 2]> {
    match formation {
        Formation::Triangle => triangle(n, spacing),
        Formation::Line => (0..n).map(|k| [0.0, k as f64 * spacing]).collect(),
        Formation::Grid => {
            let side = (n as f64).sqrt().ceil().max(1.0) as usize;
            (0..n)
                .map(|k| [-((k / side) as f64) * spacing, (k % side) as f64 * spacing])
                .collect()
        }
    }
}

/// The common path a formation tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "tools", derive(clap::ValueEnum))]
pub enum Route {
    Circle,
    FigureEight,
    Line,
}

impl Route {
    pub fn trajectory(self) -> Trajectory {
        let path = match self {
            Route::Circle => Path::Circle {
                radius: 6.0,
                speed: 0.8,
            },
            Route::FigureEight => Path::FigureEight {
                size: 6.0,
                speed: 0.8,
            },
            Route::Line => Path::Line {
                speed: 0.8,
                direction: 0.0,
            },
        };
        Trajectory::new(path, Heading::Fixed(0.0))
    }
}

/// A fault to inject: `VEHICLE:ACTUATOR@TIME[:MAGNITUDE]` on the command line (vehicle 1-based,
/// magnitude in N·m, 0.5 by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    pub vehicle: usize,
    pub fault: ActuatorFault,
}

/// Text that is not `VEHICLE:ACTUATOR@TIME[:MAGNITUDE]`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected VEHICLE:ACTUATOR@TIME[:MAGNITUDE], e.g. 2:2@50:0.5; got {0:?}")]
pub struct InvalidFaultSpec(pub String);

impl std::str::FromStr for FaultSpec {
    type Err = InvalidFaultSpec;
    fn from_str(s: &str) -> Result<Self, InvalidFaultSpec> {
        let bad = || InvalidFaultSpec(s.to_string());
        let (vehicle, rest) = s.split_once(':').ok_or_else(bad)?;
        let (actuator, rest) = rest.split_once('@').ok_or_else(bad)?;
        let (time, magnitude) = match rest.split_once(':') {
            Some((t, m)) => (t, Some(m)),
            None => (rest, None),
        };
        let vehicle: usize = vehicle
            .trim_start_matches("ugv")
            .parse()
            .map_err(|_| bad())?;
        let actuator: u8 = actuator.parse().map_err(|_| bad())?;
        let onset: f64 = time.parse().map_err(|_| bad())?;
        let magnitude: f64 = magnitude
            .map(str::parse)
            .transpose()
            .map_err(|_| bad())?
            .unwrap_or(0.5);
        if vehicle == 0
            || !(1..=4).contains(&actuator)
            || !onset.is_finite()
            || onset < 0.0
            || !magnitude.is_finite()
        {
            return Err(bad());
        }
        Ok(FaultSpec {
            vehicle,
            fault: ActuatorFault::bias(actuator, onset, magnitude),
        })
    }
}

/// `n` vehicles `ugv1..ugvN` in a formation on a route, with the given faults.
pub fn formation(
    n: usize,
    shape: Formation,
    route: Route,
    faults: &[FaultSpec],
    duration: f64,
    seed: u64,
) -> Vec<Member> {
    let tr = route.trajectory();
    offsets(shape, n, 1.0)
        .into_iter()
        .enumerate()
        .map(|(i, offset)| {
            let mut sim = SimConfig::new(tr.with_offset(offset));
            sim.duration = duration;
            sim.seed = seed.wrapping_mul(31).wrapping_add(i as u64);
            sim.faults = faults
                .iter()
                .filter(|f| f.vehicle == i + 1)
                .map(|f| f.fault)
                .collect();
            Member {
                name: format!("ugv{}", i + 1),
                sim,
            }
        })
        .collect()
}

/// The paper's swarm: five UGVs in a triangle formation tracking a common circle; actuator 2 of
/// UGV2 and actuator 3 of UGV5 fail at 50 s.
pub fn paper_swarm(duration: f64, seed: u64) -> Vec<Member> {
    formation(
        5,
        Formation::Triangle,
        Route::Circle,
        &paper_faults(),
        duration,
        seed,
    )
}

pub fn paper_faults() -> Vec<FaultSpec> {
    vec![
        FaultSpec {
            vehicle: 2,
            fault: ActuatorFault::bias(2, 50.0, 0.5),
        },
        FaultSpec {
            vehicle: 5,
            fault: ActuatorFault::bias(3, 50.0, 0.5),
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_specs_parse() {
        let f: FaultSpec = "2:3@50:0.25".parse().unwrap();
        assert_eq!((f.vehicle, f.fault.actuator, f.fault.onset), (2, 3, 50.0));
        let f: FaultSpec = "ugv5:1@10".parse().unwrap();
        assert_eq!(f.fault, ActuatorFault::bias(1, 10.0, 0.5));
        assert!("2:5@50".parse::<FaultSpec>().is_err());
        assert!("0:1@50".parse::<FaultSpec>().is_err());
        assert!("2-1@50".parse::<FaultSpec>().is_err());
    }

    #[test]
    fn triangle_rows() {
        let t = triangle(5, 1.0);
        assert_eq!(t[0], [0.0, 0.0]);
        assert_eq!(t[1], [-1.0, -0.5]);
        assert_eq!(t[2], [-1.0, 0.5]);
        assert_eq!(t[3], [-2.0, -1.0]);
        assert_eq!(t[4], [-2.0, 0.0]);
    }
}
