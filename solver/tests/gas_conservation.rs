//! Mass conservation of the gas solver with the spouted-bed boundaries: a
//! central jet through the bottom, pressure outlet on top.
//!
//! The projection makes every cell's continuity balance exact up to the
//! round-off of the sparse Cholesky solve, so the outflow equals the inflow
//! at every step (and therefore at the steady state), and a change of the
//! porosity field shows up as exactly −∫∂ε/∂t dV in the flow balance.

use spout_solver::gas::{GasConfig, GasError, GasSolver, Inlet, Top, Turbulence};

fn jet_config() -> GasConfig {
    GasConfig {
        width: 0.15,
        height: 0.3,
        depth: 0.015,
        nx: 30,
        ny: 60,
        density: 1.2,
        viscosity: 1.8e-5,
        gravity: [0.0, -9.81],
        // 12 mm jet: partly covers two faces (dx = 5 mm).
        inlet: Inlet::Jet {
            width: 0.012,
            velocity: 0.05,
        },
        top: Top::Outlet { pressure: 0.0 },
        dt: 0.2,
        turbulence: Turbulence::Laminar,
    }
}

#[test]
fn jet_inflow_equals_outflow_every_step_and_at_steady_state() {
    let cfg = jet_config();
    let mut gas = GasSolver::new(&cfg).unwrap();
    let q_in = 0.012 * 0.05 * 0.015;
    let mut worst = 0.0f64;
    let mut last = None;
    for _ in 0..2000 {
        let s = gas.step().unwrap();
        assert!(
            (s.inflow - q_in).abs() <= 1e-15,
            "inflow {} ≠ {q_in}",
            s.inflow
        );
        worst = worst.max((s.outflow - s.inflow).abs() / q_in);
        assert!(s.continuity_residual < 1e-10, "{s:?}");
        last = Some(s);
        if s.relative_change < 1e-7 {
            break;
        }
    }
    let s = last.unwrap();
    eprintln!(
        "{} steps, last {s:?}; worst |out − in|/in = {worst:.2e}",
        gas.steps()
    );
    assert!(s.relative_change < 1e-7, "no steady state: {s:?}");
    assert!(worst < 1e-10, "mass imbalance {worst}");
}

#[test]
fn porosity_change_enters_the_mass_balance() {
    let mut cfg = jet_config();
    cfg.dt = 0.02;
    let mut gas = GasSolver::new(&cfg).unwrap();
    for _ in 0..20 {
        gas.step().unwrap();
    }
    let grid = *gas.grid();
    // Particles arrive in a band of cells: ε drops from 1 to 0.6 there.
    let mut eps = vec![1.0; grid.n_cells()];
    for j in 10..20 {
        for i in 10..20 {
            eps[grid.cell(i, j)] = 0.6;
        }
    }
    gas.set_porosity(&eps).unwrap();
    let s = gas.step().unwrap();
    // Gas volume displaced per second by the particles, m³/s.
    let displaced = 100.0 * 0.4 * grid.dx * grid.dy * grid.depth / cfg.dt;
    let balance = s.outflow - s.inflow - displaced;
    eprintln!(
        "out {:.6e} in {:.6e} displaced {displaced:.6e}",
        s.outflow, s.inflow
    );
    assert!(balance.abs() < 1e-10 * displaced, "balance {balance}");
    assert!(s.continuity_residual < 1e-10, "{s:?}");
    // The next step, with ε frozen, is back to inflow = outflow.
    let s = gas.step().unwrap();
    assert!((s.outflow - s.inflow).abs() < 1e-10 * s.inflow, "{s:?}");
}

#[test]
fn same_input_gives_bitwise_same_output() {
    let run = || {
        let mut gas = GasSolver::new(&jet_config()).unwrap();
        for _ in 0..50 {
            gas.step().unwrap();
        }
        (gas.u().to_vec(), gas.v().to_vec(), gas.p().to_vec())
    };
    assert_eq!(run(), run());
}

#[test]
fn bad_inputs_are_typed_errors() {
    let mut cfg = jet_config();
    cfg.dt = 0.0;
    assert!(matches!(
        GasSolver::new(&cfg),
        Err(GasError::Config { field: "dt", .. })
    ));
    let mut gas = GasSolver::new(&jet_config()).unwrap();
    let mut eps = vec![1.0; gas.grid().n_cells()];
    eps[7] = 0.0;
    assert!(matches!(gas.set_porosity(&eps), Err(GasError::Input(_))));
    eps[7] = f64::NAN;
    assert!(matches!(gas.set_porosity(&eps), Err(GasError::Input(_))));
    let n = gas.u().len();
    let m = gas.v().len();
    let mut beta = vec![0.0; n];
    beta[3] = -1.0;
    assert!(matches!(
        gas.set_particle_reaction(&vec![0.0; n], &vec![0.0; m], &beta, &vec![0.0; m]),
        Err(GasError::Input(_))
    ));
}

/// Issue 3, test 7 (gas part): a laminar 20 m/s jet through 5 mm cells at
/// Δt = 1 ms (Courant ≈ 4, cell Péclet ≈ 7000) is beyond the laminar
/// central scheme; the run must stop with the typed `Unstable` error naming
/// the speed, never produce garbage or NaN (the wiggles grow from 22 to
/// 190 m/s over 500 steps and the guard stops the run at step 511). The
/// same jet with k–ε runs.
#[test]
fn an_unstable_laminar_jet_stops_with_a_typed_error_and_k_epsilon_runs() {
    let mut cfg = jet_config();
    cfg.inlet = Inlet::Jet {
        width: 0.01,
        velocity: 20.0,
    };
    cfg.dt = 1e-3;
    let mut gas = GasSolver::new(&cfg).unwrap();
    let mut stats = Vec::new();
    let err = (0..2000).find_map(|i| match gas.step() {
        Ok(s) => {
            if i % 100 == 0 {
                stats.push(s.max_speed);
            }
            None
        }
        Err(e) => Some(e),
    });
    eprintln!("laminar: {err:?}; max speed every 100 steps {stats:?}");
    assert!(matches!(err, Some(GasError::Unstable { .. })), "{err:?}");
    cfg.turbulence = Turbulence::KEpsilon {
        intensity: 0.05,
        length_scale: 0.0007,
    };
    let mut gas = GasSolver::new(&cfg).unwrap();
    let mut last = None;
    for _ in 0..300 {
        last = Some(gas.step().unwrap());
    }
    let s = last.unwrap();
    eprintln!("k-epsilon: {s:?}");
    assert!(s.max_speed < 2.0 * 20.0, "{s:?}");
    assert!((s.outflow - s.inflow).abs() < 1e-10 * s.inflow, "{s:?}");
}
