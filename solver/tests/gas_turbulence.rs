//! Issue 3, test 6: standard k–ε with wall functions in a fully developed
//! turbulent channel between the side walls.
//!
//! Air (ρ = 1.2 kg/m³, μ = 1.8e-5 Pa·s) at a bulk 10 m/s through a 0.1 m
//! wide, 10 m tall channel (50 hydraulic diameters), 40 × 50 cells, no
//! gravity, to a steady state. The friction velocity comes from the
//! developed pressure gradient by the force balance τ_w = −(dp/dy)·W/2 —
//! not from the wall function, so the check is not circular — and the mean
//! velocity in the log region (the three cells next to the wall-function
//! cell, y⁺ ≈ 100–300, all below 0.2 of the half width) must follow
//! u⁺ = ln(y⁺)/0.41 + 5.2 within 5%.

use spout_solver::gas::{GasConfig, GasSolver, Inlet, Top, Turbulence};

#[test]
fn k_epsilon_channel_follows_the_log_law() {
    let (w, h, u_b, rho, mu) = (0.1, 10.0, 10.0, 1.2, 1.8e-5);
    let cfg = GasConfig {
        width: w,
        height: h,
        depth: 0.015,
        nx: 40,
        ny: 50,
        density: rho,
        viscosity: mu,
        gravity: [0.0, 0.0],
        inlet: Inlet::Uniform { velocity: u_b },
        top: Top::Outlet { pressure: 0.0 },
        dt: 0.02,
        turbulence: Turbulence::KEpsilon {
            intensity: 0.05,
            length_scale: 0.07 * 2.0 * w,
        },
    };
    let mut gas = GasSolver::new(&cfg).unwrap();
    let stats = gas.run_to_steady(2000, 1e-7).unwrap();
    eprintln!("{} steps: {stats:?}", gas.steps());
    assert!(stats.relative_change < 1e-7, "not steady: {stats:?}");
    assert!(stats.continuity_residual < 1e-10, "{stats:?}");

    let g = *gas.grid();
    // Fully developed: the profile no longer changes along the channel.
    let mut drift = 0.0f64;
    for i in 0..g.nx {
        let (a, b) = (gas.v_at(g.xc(i), 7.0), gas.v_at(g.xc(i), 9.0));
        drift = drift.max((a - b).abs() / u_b);
    }
    eprintln!("profile drift between y = 7 m and 9 m: {drift:.2e} of the bulk");
    assert!(drift < 0.01, "not developed: {drift}");

    let (j1, j2) = (36, 46);
    let ic = g.nx / 2;
    let p = gas.p();
    let dpdy = (p[g.cell(ic, j2)] - p[g.cell(ic, j1)]) / ((j2 - j1) as f64 * g.dy);
    let tau_w = -dpdy * w / 2.0;
    let u_tau = (tau_w / rho).sqrt();
    let nu = mu / rho;
    eprintln!(
        "dp/dy = {dpdy:.4} Pa/m, u_tau = {u_tau:.4} m/s, Re_tau = {:.0}",
        u_tau * 0.5 * w / nu
    );
    // Dean (1978) correlation for the developed channel, c_f = 0.073 Re^(−1/4)
    // with Re = ρU_bW/μ over the full width: the wall shear within 10% (the
    // correlation's own scatter is several per cent).
    let re = rho * u_b * w / mu;
    let tau_dean = 0.5 * rho * u_b * u_b * 0.073 * re.powf(-0.25);
    let rel = (tau_w - tau_dean).abs() / tau_dean;
    eprintln!("tau_w = {tau_w:.4} Pa, Dean {tau_dean:.4} Pa, rel {rel:.3}");
    assert!(rel < 0.1, "wall shear off Dean by {rel}");
    let y_row = 0.5 * (j1 + j2) as f64 * g.dy;
    let mut worst = 0.0f64;
    for i in 0..6 {
        let y = g.xc(i);
        let yp = y * u_tau / nu;
        let up = gas.v_at(y, y_row) / u_tau;
        let law = yp.ln() / 0.41 + 5.2;
        eprintln!(
            "  y = {y:.5} m  y+ = {yp:6.1}  u+ = {up:6.3}  log law {law:6.3}  err {:+.2}%",
            100.0 * (up - law) / law
        );
        if (1..=3).contains(&i) {
            worst = worst.max((up - law).abs() / law);
        }
    }
    eprintln!("log region: max |u+ − law| / law = {worst:.3}");
    assert!(worst < 0.05, "log law off by {worst}");
    // The turbulence must matter: μ_t ≫ μ in the core.
    let mt = gas.turbulent_viscosity()[g.cell(ic, 40)];
    assert!(mt > 50.0 * mu, "μ_t = {mt} Pa·s");
}
