//! `spout study stability --quick` end to end through the binary: a sample
//! of the stability maps (the fast points), checked against the guards and
//! case validation. See docs/stability.md.

mod common;

use common::{num, read_csv, spout, temp_dir, text};

#[test]
fn the_quick_stability_map_has_no_silent_failure_where_a_user_can_go() {
    let dir = temp_dir("stability");
    let out = spout(&[
        "study",
        "stability",
        "--quick",
        "--out",
        dir.to_str().expect("path"),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    for file in [
        "dem.csv",
        "dem.svg",
        "gas_k_epsilon.csv",
        "gas_k_epsilon.svg",
        "gas_laminar.csv",
        "gas_laminar.svg",
        "porosity.csv",
    ] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }

    // DEM: every point that is not stable has dt > t_c/5, so case validation
    // rejects it; no point validation accepts fails, silently or otherwise.
    let dem = read_csv(&dir.join("dem.csv")).1;
    assert!(dem.len() >= 10, "{} DEM points", dem.len());
    for p in &dem {
        let accepted = p["validation_accepts"] == "true";
        let fraction = num(p, "dt_over_tc");
        // (At exactly t_c/5 validation may go either way: the case is read
        // from JSON text, which can move the step by one ulp.)
        assert!(!accepted || fraction <= 0.2, "accepted beyond t_c/5: {p:?}");
        assert!(accepted || fraction >= 0.2, "rejected below t_c/5: {p:?}");
        if p["outcome"] != "stable" {
            assert!(
                !accepted && fraction > 0.2,
                "unstable point inside the validated range: {p:?}"
            );
        }
    }
    // The map reaches both failure modes beyond the limit: at dt = t_c a guard
    // stops every run (no silent NaN).
    assert!(dem.iter().any(|p| p["outcome"] == "guarded"));
    for p in dem.iter().filter(|p| num(p, "dt_over_tc") >= 1.0) {
        assert_eq!(p["outcome"], "guarded", "{p:?}");
    }

    // Gas: no validation rule for the gas step exists yet. k-epsilon (the
    // spouted-bed model) is stable at nominal Courant numbers up to 2; the
    // laminar model at a resolved, slow jet (at spouting speeds it fails
    // whatever the step, see docs/stability.md).
    for model in ["k_epsilon", "laminar"] {
        let gas = read_csv(&dir.join(format!("gas_{model}.csv"))).1;
        assert!(gas.len() >= 4, "{model}: {} points", gas.len());
        for p in &gas {
            let in_scope = match model {
                "k_epsilon" => num(p, "courant_nominal") <= 2.0,
                _ => num(p, "inlet_m_per_s") <= 1.0,
            };
            if in_scope {
                assert_eq!(p["outcome"], "stable", "{model}: {p:?}");
            }
            // Mass is conserved wherever the run went to the end.
            if p["steps_done"] == p["steps"] {
                assert!(num(p, "mass_imbalance") <= 1e-8, "{model}: {p:?}");
            }
        }
    }

    // Porosity cells: a fluidized bed at 2 u_mf carries its buoyant weight
    // (within 10%) at every cell size validation accepts, down to its limit
    // of 1.5 d; the gas conserves mass there.
    let porosity = read_csv(&dir.join("porosity.csv")).1;
    assert!(porosity.len() >= 2, "{} porosity points", porosity.len());
    for p in &porosity {
        let accepted = p["validation_accepts"] == "true";
        assert_eq!(
            accepted,
            num(p, "cell_over_diameter") >= 1.5 - 1e-9,
            "validation's cell rule: {p:?}"
        );
        if accepted {
            assert_eq!(p["outcome"], "stable", "{p:?}");
            assert!((num(p, "dp_over_weight") - 1.0).abs() <= 0.1, "{p:?}");
            assert!(num(p, "max_continuity_residual") <= 1e-8, "{p:?}");
        }
    }
    assert!(dir.join("porosity.svg").is_file(), "porosity.svg missing");
    let _ = std::fs::remove_dir_all(&dir);
}
