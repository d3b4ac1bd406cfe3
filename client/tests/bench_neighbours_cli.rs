//! `spout bench neighbours` through the binary, on a small settled bed: the
//! builds run, the phases add up to no more than the builds took, and the
//! rebuilt list keeps every tangential spring of the settled bed (each
//! particle stays within a quarter skin of its settled place, so no
//! touching pair leaves the list).

use std::process::Command;

#[test]
fn rebuilds_of_a_jittered_settled_bed_keep_every_spring() {
    let out = Command::new(env!("CARGO_BIN_EXE_spout"))
        .args(["bench", "neighbours", "--particles", "400", "--builds", "4"])
        .arg("--json")
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("one JSON line on stdout");
    let num = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["particles"], 400);
    assert_eq!(r["builds"], 4);
    // 400 spheres cover the bench slab's floor about 1.3 times, so many of
    // their contacts are with the walls: some 1.3 touching pairs per sphere
    // (each pair held once) where a deep bed has 2.75.
    let settled = num("springs_per_particle_settled");
    assert!((1.0..4.0).contains(&settled), "{r}");
    assert_eq!(num("springs_per_particle"), settled, "{r}");
    assert!(num("pairs_per_particle") >= settled, "{r}");
    let phases = &r["phase_ns_per_particle"];
    let sum: f64 = ["sort", "rows", "springs", "blocks"]
        .iter()
        .map(|k| phases[k].as_f64().expect("phase"))
        .sum();
    let max = num("ns_per_particle_build_max");
    assert!(sum > 0.0 && sum <= max * 1.0001, "{r}");
}
