//! The observer design against matrices from an independent model (tests/data, copied from
//! ../shared/vectors/uio_design_points.json).

use nalgebra::{DMatrix, Matrix6, Matrix6x4};
use serde::Deserialize;
use ugv_fdi::detector::{Design, ObserverPoles};
use ugv_fdi::dynamics::VehicleParams;

#[derive(Deserialize)]
struct File {
    params: VehicleParams,
    h: f64,
    points: Vec<Point>,
}

#[derive(Deserialize)]
struct Point {
    theta: f64,
    theta_dot: f64,
    friction: f64,
    #[serde(rename = "B")]
    b: Vec<Vec<f64>>,
    #[serde(rename = "Abar")]
    a_bar: Vec<Vec<f64>>,
    observers: Vec<Observer>,
}

#[derive(Deserialize)]
struct Observer {
    actuator: usize,
    #[serde(rename = "H")]
    h: Vec<Vec<f64>>,
    #[serde(rename = "P")]
    p: Vec<Vec<f64>>,
    #[serde(rename = "G")]
    g: Vec<Vec<f64>>,
    #[serde(rename = "Atilde")]
    a_tilde: Vec<Vec<f64>>,
}

fn matrix(rows: &[Vec<f64>]) -> DMatrix<f64> {
    DMatrix::from_row_iterator(rows.len(), rows[0].len(), rows.iter().flatten().copied())
}

fn assert_close(what: &str, ours: DMatrix<f64>, theirs: DMatrix<f64>) {
    assert_eq!(ours.shape(), theirs.shape(), "{what}: shape");
    let diff = (&ours - &theirs).amax();
    // The vectors' entries are O(1..30); 1e-9 catches any sign or factor error.
    assert!(
        diff < 1e-9,
        "{what}: max difference {diff}\nours {ours}\ntheirs {theirs}"
    );
}

fn dyn6(m: &Matrix6<f64>) -> DMatrix<f64> {
    DMatrix::from_column_slice(6, 6, m.as_slice())
}

fn dyn64(m: &Matrix6x4<f64>) -> DMatrix<f64> {
    DMatrix::from_column_slice(6, 4, m.as_slice())
}

#[test]
fn design_matches_independent_vectors() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/uio_design_points.json"
    ))
    .unwrap();
    let file: File = serde_json::from_str(&text).unwrap();
    assert!((file.params.h() - file.h).abs() < 1e-12);
    assert_eq!(file.points.len(), 4);
    for pt in &file.points {
        let mut params = file.params;
        params.friction = pt.friction;
        let d = Design::new(params, pt.friction, ObserverPoles::default());
        let at = format!("θ={} θ̇={} β={}", pt.theta, pt.theta_dot, pt.friction);
        assert_close(
            &format!("B {at}"),
            dyn64(&params.input_matrix(pt.theta)),
            matrix(&pt.b),
        );
        assert_close(&format!("Abar {at}"), dyn6(&d.a_bar()), matrix(&pt.a_bar));
        assert_eq!(pt.observers.len(), 4);
        for o in &pt.observers {
            let m = d.observer(o.actuator - 1, pt.theta, pt.theta_dot);
            let w = format!("observer {} {at}", o.actuator);
            assert_close(&format!("H {w}"), dyn64(&m.h), matrix(&o.h));
            assert_close(&format!("P {w}"), dyn6(&m.p), matrix(&o.p));
            assert_close(&format!("G {w}"), dyn64(&m.g), matrix(&o.g));
            assert_close(&format!("Atilde {w}"), dyn6(&m.a_tilde), matrix(&o.a_tilde));
        }
    }
}
