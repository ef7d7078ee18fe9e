//! Formations of simulated vehicles: the paper's swarm scenario (section 4.2) and its kin.

use crate::dynamics::ActuatorFault;
use crate::sim::SimConfig;
use crate::trajectory::{Heading, Path, Trajectory};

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

/// The paper's swarm: five UGVs in a triangle formation tracking a common circle; actuator 2 of
/// UGV2 and actuator 3 of UGV5 fail at 50 s.
pub fn paper_swarm(duration: f64, seed: u64) -> Vec<Member> {
    let path = Path::Circle {
        radius: 6.0,
        speed: 0.8,
    };
    triangle(5, 1.0)
        .into_iter()
        .enumerate()
        .map(|(i, offset)| {
            let mut sim =
                SimConfig::new(Trajectory::new(path, Heading::Fixed(0.0)).with_offset(offset));
            sim.duration = duration;
            sim.seed = seed.wrapping_mul(31).wrapping_add(i as u64);
            match i + 1 {
                2 => sim.faults.push(ActuatorFault::bias(2, 50.0, 0.5)),
                5 => sim.faults.push(ActuatorFault::bias(3, 50.0, 0.5)),
                _ => {}
            }
            Member {
                name: format!("ugv{}", i + 1),
                sim,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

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
