//! Issue 3, test 2: the lid-driven square cavity at Re = 100 and Re = 400,
//! laminar, against Ghia, Ghia & Shin (1982), J. Comput. Phys. 48, 387–411,
//! Tables I and II (read from `../shared/reference`, not copied).
//!
//! Unit cavity, lid speed 1 m/s, ρ = 1 kg/m³, μ = 1/Re Pa·s; 64 × 64 cells;
//! pseudo-time marching with Δt = 0.05 s (lid Courant number 3.2, allowed by
//! the implicit predictor) until the largest velocity change per step is
//! below 1e-7 of the lid speed.

use spout_solver::gas::{GasConfig, GasSolver, Inlet, Top, Turbulence};

const U_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/reference/ghia1982_u_vertical_centreline.csv"
);
const V_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/reference/ghia1982_v_horizontal_centreline.csv"
);

/// Rows of (coordinate, re100, re400) from a Ghia CSV, comments skipped.
fn read_ghia(path: &str) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .skip(1) // header
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.trim().parse().unwrap()).collect();
            (f[0], f[1], f[2])
        })
        .collect()
}

fn cavity(re: f64, n: usize) -> GasSolver {
    let cfg = GasConfig {
        width: 1.0,
        height: 1.0,
        depth: 1.0,
        nx: n,
        ny: n,
        density: 1.0,
        viscosity: 1.0 / re,
        gravity: [0.0, 0.0],
        inlet: Inlet::Closed,
        top: Top::Lid { velocity: 1.0 },
        dt: 0.05,
        turbulence: Turbulence::Laminar,
    };
    let mut gas = GasSolver::new(&cfg).unwrap();
    let stats = gas.run_to_steady(4000, 1e-7).unwrap();
    eprintln!(
        "Re {re}: {} steps, t = {:.2} s, change {:.2e}, continuity {:.2e}",
        gas.steps(),
        stats.time,
        stats.relative_change,
        stats.continuity_residual
    );
    assert!(stats.relative_change < 1e-7, "not steady: {stats:?}");
    assert!(stats.continuity_residual < 1e-10, "{stats:?}");
    gas
}

/// Largest deviation from Ghia along both centre-lines.
///
/// The published Re = 400 value v(x = 0.9063) = −0.23827 breaks the
/// monotone trend of its neighbours (the CSV header flags it as a suspected
/// misprint). It is left out of the 0.03 check; instead the simulated value
/// must lie between its neighbours' published values, v(0.9453) and
/// v(0.8594), as the trend requires.
fn compare(gas: &GasSolver, column: usize) -> (f64, f64) {
    let pick = |r: &(f64, f64, f64)| if column == 100 { r.1 } else { r.2 };
    let mut worst_u = 0.0f64;
    for r in read_ghia(U_PATH) {
        let sim = gas.u_at(0.5, r.0);
        let err = (sim - pick(&r)).abs();
        eprintln!(
            "  u(0.5, {:.4}) = {sim:+.5}  ghia {:+.5}  err {err:.4}",
            r.0,
            pick(&r)
        );
        worst_u = worst_u.max(err);
    }
    let rows = read_ghia(V_PATH);
    let mut worst_v = 0.0f64;
    for (k, r) in rows.iter().enumerate() {
        let sim = gas.v_at(r.0, 0.5);
        let err = (sim - pick(r)).abs();
        eprintln!(
            "  v({:.4}, 0.5) = {sim:+.5}  ghia {:+.5}  err {err:.4}",
            r.0,
            pick(r)
        );
        if column == 400 && (r.0 - 0.9063).abs() < 1e-6 {
            let (a, b) = (pick(&rows[k - 1]), pick(&rows[k + 1]));
            assert!(
                sim < a.max(b) && sim > a.min(b),
                "v(0.9063) = {sim} not between its neighbours {a} and {b}"
            );
            continue;
        }
        worst_v = worst_v.max(err);
    }
    (worst_u, worst_v)
}

#[test]
fn lid_driven_cavity_re100_matches_ghia() {
    let gas = cavity(100.0, 64);
    let (eu, ev) = compare(&gas, 100);
    eprintln!("Re 100: max |Δu| = {eu:.4}, max |Δv| = {ev:.4}");
    assert!(eu < 0.03 && ev < 0.03, "u {eu}, v {ev}");
}

#[test]
fn lid_driven_cavity_re400_matches_ghia() {
    let gas = cavity(400.0, 64);
    let (eu, ev) = compare(&gas, 400);
    eprintln!("Re 400: max |Δu| = {eu:.4}, max |Δv| = {ev:.4}");
    assert!(eu < 0.03 && ev < 0.03, "u {eu}, v {ev}");
}
