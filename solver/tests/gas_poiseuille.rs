//! Issue 3, test 1: laminar plane Poiseuille flow between the side walls.
//!
//! A 10 mm wide, 60 mm tall channel of air (ρ = 1.2 kg/m³, μ = 1.8e-5 Pa·s)
//! fed uniformly at U = 0.02 m/s from the bottom (Re = ρUW/μ ≈ 13, entrance
//! length ≈ (0.6 + 0.056 Re)·W ≈ 14 mm), pressure outlet on top, gravity on.
//! Downstream the profile must be the parabola v(x) = 6U·x(W − x)/W² within
//! 1% of its peak 1.5U, and the pressure gradient the Hagen–Poiseuille value
//! plus the hydrostatic head, dp/dy = −12μU/W² − ρg, within 1%.

use spout_solver::gas::{GasConfig, GasSolver, Inlet, Top, Turbulence};

#[test]
fn developed_channel_flow_is_the_poiseuille_parabola() {
    let (w, h, u_in, rho, mu, g) = (0.01, 0.06, 0.02, 1.2, 1.8e-5, 9.81);
    let cfg = GasConfig {
        width: w,
        height: h,
        depth: 0.015,
        nx: 20,
        ny: 60,
        density: rho,
        viscosity: mu,
        gravity: [0.0, -g],
        inlet: Inlet::Uniform { velocity: u_in },
        top: Top::Outlet { pressure: 0.0 },
        dt: 0.2,
        turbulence: Turbulence::Laminar,
    };
    let mut gas = GasSolver::new(&cfg).unwrap();
    let stats = gas.run_to_steady(5000, 1e-9).unwrap();
    eprintln!("{} steps: {stats:?}", gas.steps());
    assert!(stats.relative_change < 1e-9, "not steady: {stats:?}");

    let grid = *gas.grid();
    let peak = 1.5 * u_in;
    let mut worst = 0.0f64;
    for y in [0.035, 0.045] {
        for i in 0..grid.nx {
            let x = grid.xc(i);
            let exact = 6.0 * u_in * x * (w - x) / (w * w);
            let sim = gas.v_at(x, y);
            worst = worst.max((sim - exact).abs() / peak);
        }
    }
    eprintln!("profile: max |v − v_exact| / v_max = {worst:.2e}");
    assert!(worst < 0.01, "profile off by {worst}");

    // Pressure gradient between two developed rows, cell-centre values.
    let (j1, j2) = (35, 45);
    let ic = grid.nx / 2;
    let p = gas.p();
    let dpdy = (p[grid.cell(ic, j2)] - p[grid.cell(ic, j1)]) / ((j2 - j1) as f64 * grid.dy);
    let exact = -12.0 * mu * u_in / (w * w) - rho * g;
    let rel = (dpdy - exact).abs() / exact.abs();
    eprintln!("dp/dy = {dpdy:.5} Pa/m, exact {exact:.5} Pa/m, rel err {rel:.2e}");
    assert!(rel < 0.01, "pressure gradient off by {rel}");
    // Frictional part alone (the hydrostatic head would hide a wrong wall
    // stress): within 1% too.
    let friction = dpdy + rho * g;
    let rel_f = (friction - (-12.0 * mu * u_in / (w * w))).abs() / (12.0 * mu * u_in / (w * w));
    eprintln!("frictional dp/dy rel err {rel_f:.2e}");
    assert!(rel_f < 0.01, "frictional gradient off by {rel_f}");
}
