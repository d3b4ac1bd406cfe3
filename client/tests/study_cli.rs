//! `spout correlate` and `spout design` end to end through the binary.

mod common;

use common::{read, spout, temp_dir, text};

#[test]
fn correlate_writes_the_fit_and_design_inverts_it() {
    let dir = temp_dir("study");
    let out_arg = dir.to_str().expect("path");
    // A noise-free sweep of the documented form (a, b, c, e, g) =
    // (0.9, -0.3, -0.25, -0.1, 2), with an extra seed column.
    let mut csv = String::from("seed,rho_star,d_star,u_star,ar,me\n");
    for rho in [1.2, 1.6, 2.0, 2.8] {
        for d in [1.0, 1.5, 2.0] {
            for u in [1.3f64, 2.0, 3.0] {
                for ar in [0.5, 1.0, 2.0] {
                    let me: f64 = 0.9
                        * f64::powf(rho, -0.3)
                        * f64::powf(d, -0.25)
                        * f64::powf(ar, -0.1)
                        * (1.0 - (-2.0 * (u - 1.0)).exp());
                    csv.push_str(&format!("1,{rho},{d},{u},{ar},{me}\n"));
                }
            }
        }
    }
    let table = dir.join("sweep.csv");
    std::fs::write(&table, csv).expect("write table");
    let out = spout(&["correlate", table.to_str().expect("path"), "--out", out_arg]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("b = -0.30000"), "{stdout}");
    let correlation = dir.join("correlation.json");
    let json: serde_json::Value = serde_json::from_str(&read(&correlation)).expect("JSON");
    assert!((json["parameters"]["g"].as_f64().unwrap_or(0.0) - 2.0).abs() < 1e-6);
    assert!(json["r2"].as_f64().unwrap_or(0.0) > 0.999_999);
    let svg = read(&dir.join("parity.svg"));
    assert_eq!(svg.matches("<circle").count(), 108);

    let out = spout(&[
        "design",
        "--target-me",
        "0.6",
        "--d-star",
        "1.5",
        "--u-star",
        "2",
        "--ar",
        "1",
        "--correlation",
        correlation.to_str().expect("path"),
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let design: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let rho = design["rho_star"]["max"].as_f64().expect("a largest rho*");
    // Analytical: 0.6 = 0.9·ρ^-0.3·1.5^-0.25·(1 − e^-2).
    let expected = f64::powf(
        0.6 / (0.9 * f64::powf(1.5, -0.25) * (1.0 - (-2.0f64).exp())),
        1.0 / -0.3,
    );
    assert!(
        (rho - expected).abs() < 1e-6 * expected,
        "{rho} vs {expected}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
