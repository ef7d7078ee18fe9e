use ugv_fdi::detector::*;
use ugv_fdi::dynamics::*;
use ugv_fdi::evaluate;
use ugv_fdi::sim::SimConfig;
use ugv_fdi::trajectory::*;
fn main() {
    for (p, h) in [
        (
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::Fixed(0.3),
        ),
        (
            Path::Line {
                speed: 1.0,
                direction: 0.5,
            },
            Heading::AlongPath,
        ),
        (
            Path::FigureEight {
                size: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        ),
    ] {
        for beta in [0.5] {
            let mut cfg = SimConfig::new(Trajectory::new(p, h));
            cfg.plant.friction = beta;
            cfg.duration = 50.0;
            cfg.seed = 77;
            let mut det = Detector::with_friction(
                VehicleParams::default(),
                DetectorConfig::default(),
                FrictionMode::Auto,
            )
            .unwrap();
            let mut k = 0;
            let out = evaluate::run_with(cfg, &mut det, |r, _s, d| {
                k += 1;
                if k % 500 == 0 {
                    println!(
                        "  t {:.1} est {:?} se {:?} armed {} nominal {:.4} th {:.4}",
                        r.sample.t,
                        d.friction_estimate(),
                        d.friction_std_error(),
                        d.is_armed(),
                        d.friction_nominal(),
                        d.thresholds()[0]
                    );
                }
            });
            println!(
                "{p:?} {h:?} beta {beta}: est {:?} armed {:?}",
                out.friction_estimate, out.armed_at
            );
        }
    }
}
