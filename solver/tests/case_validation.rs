//! The case format: defaults, and invalid cases each rejected naming the field.

mod common;

use common::base_case;
use serde_json::{Value, json};
use spout_solver::case::{ContactLaw, InletKind};
use spout_solver::{Case, CaseError};

fn error_of(case: Value) -> CaseError {
    match Case::from_value(case) {
        Err(e) => e,
        Ok(c) => c.validate().expect_err("case must be rejected"),
    }
}

fn with(path: &[&str], value: Value) -> Value {
    let mut case = base_case();
    let mut node = &mut case;
    for key in &path[..path.len() - 1] {
        node = if let Ok(i) = key.parse::<usize>() {
            &mut node[i]
        } else {
            &mut node[*key]
        };
    }
    node[path[path.len() - 1]] = value;
    case
}

/// `with`, on a case whose gas is on at 1 m/s.
fn gas_on(path: &[&str], value: Value) -> Value {
    let mut case = with(path, value);
    case["physics"]["gas"] = json!(true);
    case["gas"]["superficial_velocity"] = json!(1.0);
    case
}

#[test]
fn a_gas_case_resolves_its_grid_step_and_inlet() {
    let mut case = base_case();
    case["physics"]["gas"] = json!(true);
    case["gas"] = json!({"u_over_umf": 2.0});
    case["bed"]["inlet"] = json!({"kind": "jet", "width": 0.01});
    let scene = common::scene(case);
    let c = scene.coupling.as_ref().expect("gas on");
    // Cells of at least 3 diameters (2 mm): 0.05/0.006 → 8, 0.1/0.006 → 16.
    assert_eq!((c.gas.nx, c.gas.ny), (8, 16));
    // The coupling interval: the largest whole number of DEM steps not
    // above 5e-4 s nor above the step that carries the jet 0.6 cells.
    let u = scene.superficial_velocity.expect("velocity");
    let jet = u * 0.05 / 0.01;
    let cell = (0.05f64 / 8.0).min(0.1 / 16.0);
    let limit = (0.6 * cell / jet).min(5e-4);
    assert!(limit < 5e-4, "the jet's Courant number decides here");
    assert!(
        c.gas.dt <= limit && c.gas.dt > limit - scene.dt,
        "{}",
        c.gas.dt
    );
    assert_eq!(c.substeps as f64 * scene.dt, c.gas.dt);
    // A slow uniform inflow: the 5e-4 s cap decides.
    let mut slow = base_case();
    slow["physics"]["gas"] = json!(true);
    slow["gas"] = json!({"superficial_velocity": 1.0});
    let slow = common::scene(slow);
    let sc = slow.coupling.as_ref().expect("gas on");
    assert!(0.6 * (0.05f64 / 8.0).min(0.1 / 16.0) / 1.0 > 5e-4);
    assert!(
        sc.gas.dt <= 5e-4 && sc.gas.dt > 5e-4 - slow.dt,
        "{}",
        sc.gas.dt
    );
    // u_over_umf uses the mixture's u_mf; the jet carries the whole flow.
    assert!((u - 2.0 * scene.mixture_umf).abs() < 1e-12);
    match c.gas.inlet {
        spout_solver::gas::Inlet::Jet { velocity, width } => {
            assert!((velocity * width - u * 0.05).abs() < 1e-12)
        }
        ref other => panic!("expected a jet, got {other:?}"),
    }
}

/// The default gas grid resolves the jet (docs/fidelity.md: the 3 d rule
/// alone spread the fidelity bed's jet over two faces at 60% of its speed).
#[test]
fn the_default_grid_resolves_the_jet() {
    use spout_solver::scene::{MAX_JET_SPREAD, default_cells, jet_cells};
    // The fidelity bed: 0.04 m wide, 0.012 m jet, 3 mm spheres. 3 d would be
    // 4 cells across, the jet on two faces at 60%: spread 20 mm / 12 mm.
    let (faces, spread) = jet_cells(0.04, 0.012, 4);
    assert_eq!(faces, 2);
    assert!((spread - 20.0 / 12.0).abs() < 1e-12);
    // The rule takes 6 cells of 6.67 mm: the jet on two faces at 90%.
    assert_eq!(default_cells(0.04, 0.3, 0.003, Some(0.012)), [6, 45]);
    let (faces, spread) = jet_cells(0.04, 0.012, 6);
    assert_eq!(faces, 2);
    assert!((spread - (2.0 * 0.04 / 6.0) / 0.012).abs() < 1e-12 && spread <= MAX_JET_SPREAD);
    // A uniform inlet keeps cells of at least 3 diameters.
    assert_eq!(default_cells(0.04, 0.3, 0.003, None), [4, 33]);
    // Whatever the jet, the cells never go below 1.5 d: a 5 mm jet in the
    // same bed cannot be resolved at >= 4.5 mm cells, so the least spread
    // in range is taken (8 cells of 5 mm: faces 15-20 and 20-25 mm hold the
    // jet 17.5-22.5 mm, spread 2).
    let [nx, ny] = default_cells(0.04, 0.3, 0.003, Some(0.005));
    assert!(0.04 / nx as f64 >= 1.5 * 0.003 && 0.3 / ny as f64 >= 0.04 / nx as f64);
    assert_eq!(nx, 8);
    assert_eq!(jet_cells(0.04, 0.005, 8), (2, 2.0));
    // And validation uses it for null cells.
    let mut case = base_case();
    case["bed"] = json!({"width": 0.04, "height": 0.3, "depth": 0.009,
                         "inlet": {"kind": "jet", "width": 0.012}});
    case["species"] = json!([{"name": "a", "diameter": 0.003, "density": 1500.0, "count": 300},
                             {"name": "b", "diameter": 0.003, "density": 2500.0, "count": 300}]);
    case["physics"]["gas"] = json!(true);
    case["gas"] = json!({"u_over_umf": 2.0});
    let scene = common::scene(case);
    let c = scene.coupling.as_ref().expect("gas on");
    assert_eq!((c.gas.nx, c.gas.ny), (6, 45));
}

/// A bed so wide that its default grid would exceed 4096 cells per axis is
/// refused, asking for `numerics.cells` (a given grid that size is refused
/// by the count check instead).
#[test]
fn a_default_grid_above_4096_cells_is_refused() {
    let mut case = gas_on(&["bed", "width"], json!(30.0));
    case["bed"]["inlet"] = json!({"kind": "jet", "width": 0.01});
    let fields: Vec<String> = error_of(case)
        .field_errors()
        .into_iter()
        .map(|e| e.field)
        .collect();
    assert!(fields.iter().any(|f| f == "numerics.cells"), "{fields:?}");
}

#[test]
fn invalid_cases_name_their_field() {
    let probe = common::scene(base_case());
    let cases: Vec<(&str, Value)> = vec![
        ("bed.width", with(&["bed", "width"], json!(0.0))),
        ("bed.height", with(&["bed", "height"], json!(-0.1))),
        ("bed.depth", with(&["bed", "depth"], json!("deep"))),
        ("bed.colour", with(&["bed", "colour"], json!("red"))),
        (
            "bed.inlet.kind",
            with(&["bed", "inlet"], json!({"kind": "nozzle"})),
        ),
        (
            "bed.inlet.width",
            with(&["bed", "inlet"], json!({"kind": "jet", "width": 0.2})),
        ),
        // Law names are checked with the gas off too.
        (
            "physics.drag",
            with(&["physics", "drag"], json!("beetstra")),
        ),
        (
            "physics.magnus_law",
            with(&["physics", "magnus_law"], json!("rubinow")),
        ),
        (
            "species[0].diameter",
            with(&["species", "0", "diameter"], json!(0.0)),
        ),
        (
            "species[0].diameter",
            with(&["species", "0", "diameter"], json!(0.012)),
        ),
        (
            "species[0].density",
            with(&["species", "0", "density"], json!(-2500.0)),
        ),
        (
            "species[0].count",
            with(&["species", "0", "count"], json!(0)),
        ),
        (
            "species",
            with(&["species", "0", "count"], json!(1_000_000)),
        ),
        ("species", with(&["species"], json!([]))),
        (
            "contact.restitution",
            with(&["contact", "restitution"], json!(1.5)),
        ),
        (
            "contact.friction",
            with(&["contact", "friction"], json!(-0.1)),
        ),
        (
            "numerics.dt_dem",
            with(&["numerics"], json!({"dt_dem": probe.contact_time})),
        ),
        (
            "gas.superficial_velocity",
            with(&["physics", "gas"], json!(true)),
        ),
        (
            "physics.drag",
            gas_on(&["physics", "drag"], json!("stokes")),
        ),
        (
            "physics.magnus_law",
            gas_on(&["physics", "magnus_law"], json!("tsuji")),
        ),
        (
            "numerics.cells",
            gas_on(&["numerics", "cells"], json!([50, 10])),
        ),
        (
            "numerics.dt_gas",
            gas_on(&["numerics", "dt_gas"], json!(probe.dt * 0.1)),
        ),
        (
            "numerics.porosity_smoothing",
            gas_on(&["numerics", "porosity_smoothing"], json!(-0.004)),
        ),
        (
            "numerics.porosity_smoothing",
            with(&["numerics", "porosity_smoothing"], json!(1.0)),
        ),
        (
            "bed.inlet.ramp",
            with(&["bed", "inlet", "ramp"], json!(-1.0)),
        ),
        (
            "physics.dimension",
            with(&["physics", "dimension"], json!("sphere")),
        ),
        ("contact.law", with(&["contact", "law"], json!("hertz"))),
        (
            "gas.u_over_umf",
            with(
                &["gas"],
                json!({"superficial_velocity": 1.0, "u_over_umf": 2.0}),
            ),
        ),
        ("run.duration", with(&["run"], json!({"seed": 1}))),
        ("run.duration", with(&["run", "duration"], json!(-1.0))),
        (
            "run.sample_interval",
            with(&["run", "sample_interval"], json!(1.0)),
        ),
        (
            "mixing.cells.nx",
            with(&["mixing"], json!({"cells": [0, 10]})),
        ),
        (
            "run.sample_interval",
            with(
                &["run"],
                json!({"duration": 1e3, "sample_interval": 1e-4, "seed": 1}),
            ),
        ),
    ];
    assert!(cases.len() >= 10);
    for (field, case) in cases {
        let err = error_of(case);
        let fields: Vec<String> = match &err {
            CaseError::Invalid(list) => list.iter().map(|e| e.field.clone()).collect(),
            other => vec![other.field().unwrap_or("").to_string()],
        };
        assert!(
            fields.iter().any(|f| f == field),
            "expected an error on {field}, got {fields:?} ({err})"
        );
    }
}

/// Sizes no run could hold are refused by validation, naming the field,
/// before anything is built for them: a count of 10^12, two counts whose
/// sum overflows 64 bits, a bed 10 km across, a bed of 10^10 particle
/// volumes, a floor of 4.4 million lattice sites. (Validation used to build
/// the lattice's member list and sites to check that a bed fits: these
/// would have aborted the process on allocation.)
#[test]
fn sizes_no_run_could_hold_are_refused_before_anything_is_built() {
    let fields_of = |case: Value| -> Vec<String> {
        error_of(case)
            .field_errors()
            .into_iter()
            .map(|e| e.field)
            .collect()
    };
    let huge = with(&["species", "0", "count"], json!(1_000_000_000_000u64));
    assert!(fields_of(huge).contains(&"species".to_string()));
    let mut overflow = base_case();
    overflow["species"] = json!([
        {"name": "a", "diameter": 0.002, "density": 2500.0, "count": 1u64 << 63},
        {"name": "b", "diameter": 0.003, "density": 2500.0, "count": 1u64 << 63}
    ]);
    assert!(fields_of(overflow).contains(&"species".to_string()));
    let bed = |width: f64, height: f64, depth: f64| {
        let mut case = base_case();
        case["bed"] = json!({"width": width, "height": height, "depth": depth,
                             "inlet": {"kind": "uniform"}});
        case
    };
    let fields = fields_of(bed(1e4, 0.1, 1e4));
    assert!(
        fields.contains(&"bed.width".to_string()) && fields.contains(&"bed.depth".to_string()),
        "{fields:?}"
    );
    // 5e4 × 5e4 × 5 diameters: each extent allowed, the volume not.
    assert_eq!(fields_of(bed(100.0, 100.0, 0.01)), vec!["bed".to_string()]);
    // 2200 × 2200 diameters of floor, 10 tall: 4.39e6 sites a layer.
    assert_eq!(
        fields_of(bed(4.4, 0.02, 4.4)),
        vec!["bed.width".to_string()]
    );
    // Just inside every limit, the same bed 2100 diameters across is valid.
    common::scene(bed(4.2, 0.02, 4.2));
}

/// Cases that are well formed but could not run sensibly, or would run
/// without bound, each refused naming the field: particles lighter than
/// the gas (a density typed in g/cm³), contacts so stiff that settling
/// alone would take more than 10^10 steps, a particle mass that overflows,
/// a gas grid of 2^21 cells.
#[test]
fn cases_that_cannot_run_sensibly_are_refused_naming_the_field() {
    let errors_of = |case: Value| -> Vec<(String, String)> {
        error_of(case)
            .field_errors()
            .into_iter()
            .map(|e| (e.field, e.message))
            .collect()
    };
    let fields_of =
        |case: Value| -> Vec<String> { errors_of(case).into_iter().map(|(f, _)| f).collect() };
    // 0.9: a density in g/cm³; with u/u_mf the derived u_mf is negative too.
    let mut buoyant = gas_on(&["species", "0", "density"], json!(0.9));
    assert_eq!(fields_of(buoyant.clone()), ["species[0].density"]);
    buoyant["gas"] = json!({"u_over_umf": 3.0});
    let fields = fields_of(buoyant);
    assert!(
        fields.contains(&"species[0].density".to_string())
            && fields.contains(&"gas.u_over_umf".to_string()),
        "{fields:?}"
    );
    // k = 1e13 N/m on 2-mm glass: t_c = 2.3e-9 s, settling up to 3.3e10
    // steps of t_c/25; at 1e11 N/m (t_c = 2.3e-8 s) 5.5e9 steps are accepted.
    let stiff = with(&["contact", "stiffness"], json!(1e13));
    assert_eq!(fields_of(stiff), ["contact.stiffness"]);
    common::scene(with(&["contact", "stiffness"], json!(1e11)));
    // A 1.6-m sphere of 1e308 kg/m³: its mass is infinite.
    let mut heavy = base_case();
    heavy["bed"] = json!({"width": 7.0, "height": 20.0, "depth": 2.0,
                          "inlet": {"kind": "uniform"}});
    heavy["species"] = json!([{"name": "boulder", "diameter": 1.6, "density": 1e308, "count": 2}]);
    heavy["mixing"] = json!({"min_particles": 2});
    assert_eq!(fields_of(heavy), ["species[0].density"]);
    // 2048 × 1024 gas cells.
    let grid = gas_on(&["numerics", "cells"], json!([2048, 1024]));
    let errors = errors_of(grid);
    assert!(
        errors
            .iter()
            .any(|(f, m)| f == "numerics.cells" && m.contains("2097152 cells")),
        "{errors:?}"
    );
}

#[test]
fn a_diameter_ratio_above_four_is_rejected() {
    let mut case = base_case();
    case["species"] = json!([
        {"name": "fine", "diameter": 0.0005, "density": 2500.0, "count": 10},
        {"name": "coarse", "diameter": 0.0025, "density": 2500.0, "count": 10}
    ]);
    let err = error_of(case);
    assert_eq!(err.field(), Some("species[1].diameter"), "{err}");
}

#[test]
fn text_that_is_not_json_is_a_syntax_error() {
    assert!(matches!(
        Case::from_json("{\"bed\": "),
        Err(CaseError::Syntax { .. })
    ));
}

#[test]
fn the_dt_limit_accepts_t_c_over_5_and_refuses_above_it() {
    for stiffness in [1000.0, 1234.0, 2500.0, 777.0, 5000.0] {
        let base = with(&["contact", "stiffness"], json!(stiffness));
        let t_c = common::scene(base.clone()).contact_time;
        let with_dt = |dt: f64| {
            let mut case = base.clone();
            case["numerics"] = json!({ "dt_dem": dt });
            case
        };
        // t_c/5 one bit above the product, as the refusal prints it (4
        // significant figures), and at the worst upward rounding of 4
        // figures (+4.99e-4 relative).
        let one_bit_up = f64::from_bits((0.2 * t_c).to_bits() + 1);
        let printed: f64 = format!("{:.3e}", t_c / 5.0).parse().unwrap_or(0.0);
        for dt in [t_c / 5.0, one_bit_up, printed, 0.2 * t_c * (1.0 + 4.99e-4)] {
            let scene = Case::from_value(with_dt(dt)).and_then(|c| c.validate());
            assert!(
                scene.is_ok(),
                "k = {stiffness}: dt = {dt:e} (t_c/5 = {:e}) refused",
                t_c / 5.0
            );
        }
        // More than 0.05% above t_c/5 is refused.
        for over in [6e-4, 1e-3, 0.1] {
            let err = error_of(with_dt(0.2 * t_c * (1.0 + over)));
            assert!(err.to_string().contains("numerics.dt_dem"), "{err}");
        }
    }
}

#[test]
fn minimal_case_gets_every_default() {
    let case = Case::from_value(json!({
        "bed": {"width": 0.15, "height": 0.6},
        "species": [{"name": "a", "diameter": 0.002, "density": 1000.0, "count": 100}],
        "run": {"duration": 1.0}
    }))
    .expect("minimal case parses");
    let scene = case.validate().expect("minimal case is valid");
    let c = &scene.case;
    assert_eq!(c.bed.depth, 0.015);
    assert_eq!(c.contact.stiffness, 1000.0);
    assert_eq!(c.run.sample_interval, 0.01);
    assert_eq!(c.mixing.cells, [6, 10]);
    let dt = c.numerics.dt_dem.expect("dt resolved");
    assert!(
        (dt / scene.contact_time - 1.0 / 15.0).abs() < 1e-12,
        "dt = t_c/15"
    );
    assert_eq!(c.contact.law, ContactLaw::KickWindowSpringDashpot);
    assert_eq!(c.bed.inlet.kind, InletKind::Jet);
    assert_eq!(c.bed.inlet.width, Some(0.01));
}

/// An inlet given in part gets the rest of the defaults: a width alone is a
/// jet of that width, a jet alone is 0.01 m wide.
#[test]
fn a_partial_inlet_gets_the_missing_defaults() {
    let inlet_of = |inlet: Value| {
        let scene = Case::from_value(with(&["bed", "inlet"], inlet))
            .and_then(|case| case.validate())
            .expect("a partial inlet is valid");
        let inlet = &scene.case.bed.inlet;
        (inlet.kind, inlet.width, inlet.ramp)
    };
    assert_eq!(
        inlet_of(json!({"width": 0.02})),
        (InletKind::Jet, Some(0.02), 0.0)
    );
    assert_eq!(
        inlet_of(json!({"kind": "jet"})),
        (InletKind::Jet, Some(0.01), 0.0)
    );
    assert_eq!(
        inlet_of(json!({"ramp": 0.05})),
        (InletKind::Jet, Some(0.01), 0.05)
    );
    assert_eq!(
        inlet_of(json!({"kind": "uniform"})),
        (InletKind::Uniform, None, 0.0)
    );
}

/// `contact.law` is always written (a checkpoint's copy of the case says
/// which law it ran with, `spout_solver::checkpoint`), the default's too,
/// and each law reads back as itself.
#[test]
fn the_contact_law_is_written_and_round_trips() {
    let case = Case::from_value(base_case()).expect("base case");
    let text = serde_json::to_value(&case).expect("serialise");
    assert_eq!(text["contact"]["law"], json!("kick_window_spring_dashpot"));
    assert_eq!(Case::from_value(text).expect("read back"), case);
    let mut linear = base_case();
    linear["contact"] = json!({"law": "linear_spring_dashpot"});
    let case = Case::from_value(linear).expect("linear-law case");
    assert_eq!(case.contact.law, ContactLaw::LinearSpringDashpot);
    let text = serde_json::to_value(&case).expect("serialise");
    assert_eq!(text["contact"]["law"], json!("linear_spring_dashpot"));
    assert_eq!(Case::from_value(text).expect("read back"), case);
}
