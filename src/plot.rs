//! `dynland plot LOG.mcap -o out.png`: the paper's Fig. 6-8 style panels from a flight log.
//!
//! Six panels (north, east, down; position on top, velocity below): the vehicle's actual state,
//! the planned (desired) state, and the estimated platform (reference point and its velocity), with
//! a vertical dashed line at the first tag detection.

use crate::log::records::{
    topics, MeasurementRecord, PlatformRecord, ReferenceRecord, VehicleRecord,
};
use crate::log::{read_topic, LogError};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::path::{Path, PathBuf};

/// Font used for the labels (Debian package fonts-dejavu-core).
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Errors of the plot command.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Reading the log failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The log has no vehicle state to plot.
    #[error("{path}: no `{topic}` messages to plot")]
    Empty {
        /// Log path.
        path: PathBuf,
        /// Missing topic.
        topic: &'static str,
    },
    /// The font could not be loaded.
    #[error("font {path}: {message} (install the Debian package fonts-dejavu-core)")]
    Font {
        /// Font path.
        path: String,
        /// Cause.
        message: String,
    },
    /// Drawing failed.
    #[error("drawing {path}: {message}")]
    Draw {
        /// Output path.
        path: PathBuf,
        /// Cause.
        message: String,
    },
}

/// Registers the label font with plotters (once per process is enough).
pub fn load_font() -> Result<(), PlotError> {
    let bytes = std::fs::read(FONT_PATH).map_err(|e| PlotError::Font {
        path: FONT_PATH.into(),
        message: e.to_string(),
    })?;
    // plotters keeps the font for the life of the process.
    let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    register_font("sans-serif", FontStyle::Normal, leaked).map_err(|_| PlotError::Font {
        path: FONT_PATH.into(),
        message: "not a valid TrueType font".into(),
    })
}

type Series = Vec<(f64, f64)>;

/// What the panels show, read from the log.
#[derive(Debug, Default)]
pub struct PlotData {
    /// Actual position per axis.
    pub actual_p: [Series; 3],
    /// Actual velocity per axis.
    pub actual_v: [Series; 3],
    /// Desired position per axis.
    pub desired_p: [Series; 3],
    /// Desired velocity per axis.
    pub desired_v: [Series; 3],
    /// Platform position (north, east).
    pub platform_p: [Series; 2],
    /// Platform velocity (north, east).
    pub platform_v: [Series; 2],
    /// First tag detection, s.
    pub first_detection_s: Option<f64>,
}

/// Reads the panels' data from a log.
pub fn read_plot_data(log: &Path) -> Result<PlotData, PlotError> {
    let mut d = PlotData::default();
    let veh: Vec<(f64, VehicleRecord)> = read_topic(log, topics::VEHICLE)?;
    if veh.is_empty() {
        return Err(PlotError::Empty {
            path: log.to_path_buf(),
            topic: topics::VEHICLE,
        });
    }
    for (t, r) in &veh {
        for i in 0..3 {
            d.actual_p[i].push((*t, r.p_ned_m[i]));
            d.actual_v[i].push((*t, r.v_ned_mps[i]));
        }
    }
    let reference: Vec<(f64, ReferenceRecord)> = read_topic(log, topics::REFERENCE)?;
    for (t, r) in &reference {
        for i in 0..3 {
            d.desired_p[i].push((*t, r.p_ned_m[i]));
            d.desired_v[i].push((*t, r.v_ned_mps[i]));
        }
    }
    let platform: Vec<(f64, PlatformRecord)> = read_topic(log, topics::PLATFORM)?;
    for (t, r) in &platform {
        for i in 0..2 {
            d.platform_p[i].push((*t, r.p_ne_m[i]));
            d.platform_v[i].push((*t, r.v_ne_mps[i]));
        }
    }
    let meas: Vec<(f64, MeasurementRecord)> = read_topic(log, topics::MEASUREMENT)?;
    d.first_detection_s = meas
        .iter()
        .find(|(_, m)| m.source == "vision")
        .map(|(_, m)| m.t_valid_s);
    Ok(d)
}

fn range(series: &[&Series]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for &(_, y) in s.iter() {
            if y.is_finite() {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(0.1);
    (lo - pad, hi + pad)
}

/// Draws the six panels of `log` into the PNG `out`.
pub fn plot(log: &Path, out: &Path) -> Result<PlotData, PlotError> {
    load_font()?;
    let d = read_plot_data(log)?;
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: out.to_path_buf(),
        message: e.to_string(),
    };
    let t0 = d.actual_p[0].first().map_or(0.0, |p| p.0);
    let t1 = d.actual_p[0].last().map_or(1.0, |p| p.0).max(t0 + 1.0);
    let root = BitMapBackend::new(out, (1500, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let panels = root.split_evenly((2, 3));
    let names = ["north", "east", "down"];
    for (k, area) in panels.iter().enumerate() {
        let (row, axis) = (k / 3, k % 3);
        let (actual, desired, platform, unit) = if row == 0 {
            (
                &d.actual_p[axis],
                &d.desired_p[axis],
                d.platform_p.get(axis),
                "m",
            )
        } else {
            (
                &d.actual_v[axis],
                &d.desired_v[axis],
                d.platform_v.get(axis),
                "m/s",
            )
        };
        let mut all = vec![actual, desired];
        if let Some(p) = platform {
            all.push(p);
        }
        let (lo, hi) = range(&all);
        let title = format!(
            "{} {} [{}]",
            if row == 0 { "position" } else { "velocity" },
            names[axis],
            unit
        );
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(44)
            .build_cartesian_2d(t0..t1, lo..hi)
            .map_err(|e| draw_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| draw_err(&e))?;
        chart
            .draw_series(LineSeries::new(
                actual.iter().copied(),
                BLUE.stroke_width(2),
            ))
            .map_err(|e| draw_err(&e))?
            .label("actual")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
        chart
            .draw_series(LineSeries::new(
                desired.iter().copied(),
                RED.stroke_width(1),
            ))
            .map_err(|e| draw_err(&e))?
            .label("desired")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
        if let Some(p) = platform {
            let green = RGBColor(0, 140, 0);
            chart
                .draw_series(LineSeries::new(p.iter().copied(), green.stroke_width(1)))
                .map_err(|e| draw_err(&e))?
                .label("platform (est.)")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], green));
        }
        if let Some(td) = d.first_detection_s {
            let dashes = (0..40).map(|i| {
                let a = lo + (hi - lo) * i as f64 / 40.0;
                let b = lo + (hi - lo) * (i as f64 + 0.5) / 40.0;
                PathElement::new(vec![(td, a), (td, b)], BLACK)
            });
            chart.draw_series(dashes).map_err(|e| draw_err(&e))?;
        }
        if k == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(|e| draw_err(&e))?;
        }
    }
    root.present().map_err(|e| draw_err(&e))?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::records::MeasurementRecord;
    use crate::log::FlightLog;

    #[test]
    fn given_log_when_plotted_then_png_written_with_detection_time() {
        if !Path::new(FONT_PATH).exists() {
            panic!("{FONT_PATH} missing: cargo xtask deps installs fonts-dejavu-core");
        }
        let dir = std::env::temp_dir().join(format!("dynland-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log_path = dir.join("f.mcap");
        let mut log = FlightLog::create(&log_path).unwrap();
        for i in 0..200 {
            let t = i as f64 * 0.05;
            log.write(
                topics::VEHICLE,
                t,
                &VehicleRecord {
                    p_ned_m: [t, (t * 0.5).sin(), -1.0],
                    v_ned_mps: [1.0, 0.5 * (t * 0.5).cos(), 0.0],
                    q_ned_frd_wxyz: [1.0, 0.0, 0.0, 0.0],
                },
            )
            .unwrap();
        }
        log.write(
            topics::MEASUREMENT,
            4.0,
            &MeasurementRecord {
                source: "vision".into(),
                t_valid_s: 3.9,
                p_ne_m: [0.0, 0.0],
                heading_rad: Some(0.0),
                outcome: "accepted".into(),
                nis: Some(1.0),
            },
        )
        .unwrap();
        log.finish().unwrap();
        let out = dir.join("f.png");
        let d = plot(&log_path, &out).unwrap();
        assert_eq!(d.first_detection_s, Some(3.9));
        let png = std::fs::read(&out).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(png.len() > 10_000, "a 1500x800 plot with lines");
        std::fs::remove_dir_all(&dir).ok();
    }
}
