//! Helpers shared by the `spout` binary's end-to-end tests: a fresh temp
//! directory, running the binary, reading its text and CSV outputs.
//! Each test file uses some of them.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{Value, json};

/// A new, empty directory under the system temp dir, unique per process,
/// tag and call (`spout-test-{tag}-{pid}-{nanos}`).
pub fn temp_dir(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let dir = std::env::temp_dir().join(format!("spout-test-{tag}-{}-{nanos}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Runs the `spout` binary built for this test with `args`, to the end.
pub fn spout(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_spout"))
        .args(args)
        .output()
        .expect("spout runs")
}

/// A process output stream as text.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).to_string()
}

/// A whole file as text; panics with the path if it cannot be read.
pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// One CSV row as column name → cell.
pub type Row = HashMap<String, String>;

/// The header and the rows of a CSV file the binary wrote. Lines starting
/// with `#` are comments; every row must have as many cells as the header
/// has columns, except that the last column may hold commas (a reason).
pub fn read_csv(path: &Path) -> (Vec<String>, Vec<Row>) {
    let text = read(path);
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(String::from)
        .collect();
    let rows = lines
        .map(|l| {
            let cells: Vec<&str> = l.splitn(header.len(), ',').collect();
            assert_eq!(cells.len(), header.len(), "{}: {l}", path.display());
            header
                .iter()
                .cloned()
                .zip(cells.iter().map(|c| c.to_string()))
                .collect()
        })
        .collect();
    (header, rows)
}

/// A cell as a number; panics with the column if it is not one.
pub fn num(row: &Row, col: &str) -> f64 {
    row[col]
        .parse()
        .unwrap_or_else(|_| panic!("{col} = {:?} is not a number", row[col]))
}

/// A DEM-only binary bed of 60 particles (30 of 1000 and 30 of 2000 kg/m³,
/// 2 mm) in 0.03 × 0.1 × 0.008 m, mixing on 2 × 3 cells, run 0.02 s and
/// sampled every `sample_interval`, s; it runs in seconds through the binary.
pub fn tiny_case(sample_interval: f64) -> Value {
    json!({
        "name": "tiny",
        "bed": {"width": 0.03, "height": 0.1, "depth": 0.008},
        "species": [
            {"name": "flotsam", "diameter": 0.002, "density": 1000.0, "count": 30},
            {"name": "jetsam", "diameter": 0.002, "density": 2000.0, "count": 30}
        ],
        "physics": {"gas": false},
        "mixing": {"cells": [2, 3], "min_particles": 5},
        "run": {"duration": 0.02, "sample_interval": sample_interval}
    })
}
