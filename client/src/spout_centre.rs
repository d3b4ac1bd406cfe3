//! Where the spout is at each sample: its centre line at the comparison's
//! heights, and from that series how far the spout swings sideways.
//!
//! The centre at height y: the mean x of the particles whose centres lie
//! within ±[`BAND_M`] of y and within ±[`crate::yue2020::SPOUT_REGION_MM`]
//! of the bed's centre line, weighted by their upward velocity (particles
//! moving down or at rest weigh nothing: the annulus drops out), in mm
//! from the centre line; `None` when no particle there moves up. The swing
//! is the standard deviation of that centre over the samples, mm: a spout
//! whose position has a spread σ_c blurs its own time-averaged profile by a
//! Gaussian of about σ_c (profile_blur's diagnosis measures the blur the
//! measurement needs beyond the simulated one).
//!
//! The run appends one line per sample and height to
//! `RUN_DIR/spout_centre.csv` (`t_s,h_over_h0,centre_mm`, empty centre for
//! `None`); a resumed run re-records the samples after its checkpoint, so
//! the reader keeps the last line of each (t, height).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{Context, Result, bail};
use nalgebra::Vector3;

/// Half-height of the band of particles at one height, m (one particle
/// diameter of the Yue bed, 2.5 mm, each side).
pub const BAND_M: f64 = 0.0025;
/// The file the run appends to, in RUN_DIR.
pub const SPOUT_CENTRE: &str = "spout_centre.csv";
/// Its header.
pub const HEADER: &str = "t_s,h_over_h0,centre_mm";

/// The upward-velocity-weighted mean x (mm from the centre line of a bed
/// `width` m wide) of the particles within ±`band` m of height `y` and
/// within ±`region_mm` of the centre line.
pub fn centre(
    position: &[Vector3<f64>],
    velocity: &[Vector3<f64>],
    width: f64,
    y: f64,
    band: f64,
    region_mm: f64,
) -> Option<f64> {
    let (mut sum_w, mut sum_wx) = (0.0, 0.0);
    for (p, v) in position.iter().zip(velocity) {
        let x_mm = (p.x - 0.5 * width) * 1e3;
        if (p.y - y).abs() <= band && x_mm.abs() <= region_mm && v.y > 0.0 {
            sum_w += v.y;
            sum_wx += v.y * x_mm;
        }
    }
    (sum_w > 0.0).then(|| sum_wx / sum_w)
}

/// The lines of one sample: `t_s,h_over_h0,centre_mm` per height.
pub fn lines(t: f64, centres: &[(f64, Option<f64>)]) -> String {
    let mut s = String::new();
    for (ratio, c) in centres {
        let _ = writeln!(
            s,
            "{t:.6},{ratio:.2},{}",
            c.map_or(String::new(), |c| format!("{c:.4}"))
        );
    }
    s
}

/// The recorded centres by height (H/H0 in hundredths) and time (µs): the
/// last line of each (t, height) wins.
pub type Record = BTreeMap<u32, BTreeMap<i64, Option<f64>>>;

/// Reads a `spout_centre.csv`.
pub fn parse(text: &str) -> Result<Record> {
    let mut record = Record::new();
    for (n, line) in text.lines().enumerate() {
        if n == 0 || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 3 {
            bail!(
                "spout centre line {}: expected 3 fields, got {line:?}",
                n + 1
            );
        }
        let t: f64 = f[0]
            .parse()
            .with_context(|| format!("spout centre line {}: time", n + 1))?;
        let ratio: f64 = f[1]
            .parse()
            .with_context(|| format!("spout centre line {}: height", n + 1))?;
        let centre = if f[2].is_empty() {
            None
        } else {
            Some(
                f[2].parse::<f64>()
                    .with_context(|| format!("spout centre line {}: centre", n + 1))?,
            )
        };
        record
            .entry((ratio * 100.0).round() as u32)
            .or_default()
            .insert((t * 1e6).round() as i64, centre);
    }
    Ok(record)
}

/// The swing at one height.
#[derive(Debug, Clone, PartialEq)]
pub struct Swing {
    /// H/H0, −.
    pub ratio: f64,
    /// First and last sample time, s.
    pub first: f64,
    pub last: f64,
    /// Samples with a centre.
    pub samples: usize,
    /// Mean centre, mm from the centre line.
    pub mean_mm: f64,
    /// Sample standard deviation of the centre, mm.
    pub sd_mm: f64,
}

/// The swing per height of a record (heights with fewer than two centres
/// are left out).
pub fn swings(record: &Record) -> Vec<Swing> {
    record
        .iter()
        .filter_map(|(&hundredths, series)| {
            let c: Vec<f64> = series.values().flatten().copied().collect();
            let (mean, sd) = crate::stats::mean_and_sd(&c)?;
            Some(Swing {
                ratio: hundredths as f64 / 100.0,
                first: *series.keys().next()? as f64 * 1e-6,
                last: *series.keys().next_back()? as f64 * 1e-6,
                samples: c.len(),
                mean_mm: mean,
                sd_mm: sd,
            })
        })
        .collect()
}

/// The swing as a markdown section.
pub fn swing_markdown(swings: &[Swing]) -> String {
    let mut s = String::from(
        "\nThe simulated spout's swing (from RUN_DIR/spout_centre.csv: the centre line at \
         each sample, the upward-velocity-weighted mean x of the particles within ±2.5 mm of \
         the height and ±40 mm of the centre line):\n\n\
         | H/H0 | samples | from (s) | to (s) | mean centre (mm) | swing σ_c (mm) |\n\
         |---|---|---|---|---|---|\n",
    );
    for w in swings {
        let _ = writeln!(
            s,
            "| {:.2} | {} | {:.3} | {:.3} | {:+.2} | {:.2} |",
            w.ratio, w.samples, w.first, w.last, w.mean_mm, w.sd_mm
        );
    }
    s
}

/// The swing as CSV.
pub fn swing_csv(swings: &[Swing]) -> String {
    let mut s = String::from("h_over_h0,samples,first_s,last_s,mean_centre_mm,swing_sd_mm\n");
    for w in swings {
        let _ = writeln!(
            s,
            "{:.2},{},{:.6},{:.6},{:.4},{:.4}",
            w.ratio, w.samples, w.first, w.last, w.mean_mm, w.sd_mm
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A spout of upward particles around x = +5 mm and a sinking annulus
    /// around it: the centre is the spout's, and particles outside the band
    /// or the region do not count.
    #[test]
    fn the_centre_is_the_upward_particles_weighted_mean() {
        let width = 0.28;
        let at = |x_mm: f64, y: f64| Vector3::new(0.5 * width + x_mm * 1e-3, y, 0.01);
        let mut position = Vec::new();
        let mut velocity = Vec::new();
        // Spout: x = 3, 5, 7 mm at 1, 2, 1 m/s → weighted mean 5 mm.
        for (x, v) in [(3.0, 1.0), (5.0, 2.0), (7.0, 1.0)] {
            position.push(at(x, 0.06));
            velocity.push(Vector3::new(0.0, v, 0.0));
        }
        // Annulus sinking, a fast particle out of the band, one out of the region.
        position.push(at(-30.0, 0.06));
        velocity.push(Vector3::new(0.0, -0.05, 0.0));
        position.push(at(-20.0, 0.07));
        velocity.push(Vector3::new(0.0, 3.0, 0.0));
        position.push(at(60.0, 0.06));
        velocity.push(Vector3::new(0.0, 3.0, 0.0));
        let c = centre(&position, &velocity, width, 0.06, BAND_M, 40.0).expect("a spout");
        assert!((c - 5.0).abs() < 1e-9, "{c}");
        assert_eq!(
            centre(&position, &velocity, width, 0.12, BAND_M, 40.0),
            None
        );
    }

    /// Lines written, a resumed stretch written again (the same samples
    /// twice count once), a height without a spout: the swing is the
    /// sample standard deviation of the centres.
    #[test]
    fn the_swing_is_the_spread_of_the_recorded_centres() {
        let mut text = String::from(HEADER);
        text.push('\n');
        let centres = [-4.0, 2.0, 4.0, -2.0];
        for (k, c) in centres.iter().enumerate() {
            text += &lines(0.005 * k as f64, &[(0.30, Some(*c)), (0.80, None)]);
        }
        // Resumed from t = 0.005: the samples from there are re-recorded.
        text += &lines(0.005, &[(0.30, Some(2.0)), (0.80, None)]);
        text += &lines(0.010, &[(0.30, Some(4.0)), (0.80, None)]);
        let record = parse(&text).expect("parses");
        assert_eq!(record[&30].len(), 4);
        let s = swings(&record);
        assert_eq!(s.len(), 1, "0.80 has no centre");
        assert_eq!(s[0].samples, 4);
        assert!(s[0].mean_mm.abs() < 1e-12);
        // Sample variance (16 + 4 + 16 + 4) / 3.
        assert!((s[0].sd_mm - (40.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert!((s[0].last - 0.015).abs() < 1e-9);
        assert!(swing_markdown(&s).contains("| 0.30 | 4 |"));
        assert!(parse("h\n1,2").is_err());
    }
}
