//! `dynland campaign report FILES... --out DIR`: the campaign figures as PNG and a Markdown
//! table, one group per JSON-line file (labelled by the file stem).
//!
//! - `success.png`: success rate per group with its 95 % Wilson interval;
//! - `landing_times.png`: distribution of the landing time since the first detection (landed
//!   runs), one histogram row per group, with the median marked;
//! - `touchdown.png`: touchdown positions in the platform frame (x forward from the plate, y
//!   right) over the deck outline, landed runs;
//! - `report.md`: runs, success and interval, landing time p50/p95, touchdown error p95,
//!   real-time factor per group.

use super::result::{RunOutcome, RunResult};
use super::stats::{self, Summary};
use super::{read_runs, CampaignError};
use dynland::plot::{load_font, PlotError};
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One group of runs (one input file).
#[derive(Debug, Clone)]
pub struct Group {
    /// Label (file stem).
    pub label: String,
    /// The runs.
    pub runs: Vec<RunResult>,
    /// Their summary.
    pub summary: Summary,
}

/// Deck outline in the platform frame: x from −deck length to 0 (the plate), y ± half width, m.
const DECK_X_M: (f64, f64) = (-0.6, 0.0);
const DECK_HALF_WIDTH_M: f64 = 0.3;

fn colour(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    C[i % C.len()]
}

/// Reads every file as one group.
pub fn read_groups(files: &[PathBuf]) -> Result<Vec<Group>, CampaignError> {
    let mut groups = vec![];
    for f in files {
        let runs = read_runs(std::slice::from_ref(f))?;
        let label = f
            .file_stem()
            .map_or_else(|| f.display().to_string(), |s| s.to_string_lossy().into());
        let summary = stats::summarize(&runs);
        groups.push(Group {
            label,
            runs,
            summary,
        });
    }
    Ok(groups)
}

fn draw_err(path: &Path, e: &dyn std::fmt::Display) -> CampaignError {
    CampaignError::Config(
        PlotError::Draw {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
        .to_string(),
    )
}

/// The Markdown table of the groups.
pub fn markdown(groups: &[Group]) -> String {
    let mut s = String::from(
        "| group | runs | landed | 95 % CI | landing time p50 / p95 (s) | touchdown error p95 (m) | real-time factor |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let f = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |x| format!("{x:.d$}"));
    for g in groups {
        let m = &g.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} ({:.1} %) | {:.1}-{:.1} % | {} / {} | {} | {:.1}x |",
            g.label,
            m.runs,
            m.landed,
            100.0 * m.success_rate,
            100.0 * m.success_ci95_low,
            100.0 * m.success_ci95_high,
            f(m.landing_time_p50_s, 2),
            f(m.landing_time_p95_s, 2),
            f(m.touchdown_error_p95_m, 3),
            m.realtime_factor
        );
    }
    s
}

fn success_png(groups: &[Group], out: &Path) -> Result<(), CampaignError> {
    let root = BitMapBackend::new(out, (900, 120 + 60 * groups.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(out, &e))?;
    let n = groups.len();
    let mut chart = ChartBuilder::on(&root)
        .caption("success rate with 95 % Wilson interval", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(10)
        .build_cartesian_2d(0.0..1.0, 0.0..n as f64)
        .map_err(|e| draw_err(out, &e))?;
    chart
        .configure_mesh()
        .x_desc("landed / runs")
        .light_line_style(TRANSPARENT)
        .y_labels(0)
        .disable_y_mesh()
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| draw_err(out, &e))?;
    for (k, g) in groups.iter().enumerate() {
        let y = (n - 1 - k) as f64;
        let m = &g.summary;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, y + 0.2), (m.success_rate, y + 0.8)],
                colour(k).mix(0.7).filled(),
            )))
            .map_err(|e| draw_err(out, &e))?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![
                    (m.success_ci95_low, y + 0.3),
                    (m.success_ci95_high, y + 0.3),
                ],
                BLACK.stroke_width(2),
            )))
            .map_err(|e| draw_err(out, &e))?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!(
                    "{} (n = {}): {:.1} % [{:.1}, {:.1}]",
                    g.label,
                    m.runs,
                    100.0 * m.success_rate,
                    100.0 * m.success_ci95_low,
                    100.0 * m.success_ci95_high
                ),
                (0.01, y + 0.62),
                ("sans-serif", 14).into_font().color(&BLACK),
            )))
            .map_err(|e| draw_err(out, &e))?;
    }
    root.present().map_err(|e| draw_err(out, &e))
}

fn landing_times_png(groups: &[Group], out: &Path) -> Result<(), CampaignError> {
    let times: Vec<Vec<f64>> = groups
        .iter()
        .map(|g| g.runs.iter().filter_map(|r| r.landing_time_s).collect())
        .collect();
    let t_max = times
        .iter()
        .flatten()
        .copied()
        .fold(1.0_f64, f64::max)
        .ceil();
    let bins = 100usize;
    let w = t_max / bins as f64;
    let root =
        BitMapBackend::new(out, (900, 60 + 170 * groups.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(out, &e))?;
    let rows = root.split_evenly((groups.len().max(1), 1));
    for (k, (g, area)) in groups.iter().zip(rows.iter()).enumerate() {
        let mut counts = vec![0usize; bins];
        for t in &times[k] {
            let i = ((t / w).floor() as usize).min(bins - 1);
            counts[i] += 1;
        }
        let c_max = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{}: landing time since first detection ({} landed of {})",
                    g.label, g.summary.landed, g.summary.runs
                ),
                ("sans-serif", 15),
            )
            .margin(8)
            .x_label_area_size(26)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..t_max, 0.0..c_max * 1.1)
            .map_err(|e| draw_err(out, &e))?;
        chart
            .configure_mesh()
            .x_desc("s")
            .y_desc("runs")
            .light_line_style(TRANSPARENT)
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(|e| draw_err(out, &e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, c)| {
                let x0 = i as f64 * w;
                Rectangle::new(
                    [(x0, 0.0), (x0 + w, *c as f64)],
                    colour(k).mix(0.7).filled(),
                )
            }))
            .map_err(|e| draw_err(out, &e))?;
        if let Some(p50) = g.summary.landing_time_p50_s {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(p50, 0.0), (p50, c_max * 1.1)],
                    BLACK.stroke_width(2),
                )))
                .map_err(|e| draw_err(out, &e))?;
        }
    }
    root.present().map_err(|e| draw_err(out, &e))
}

fn touchdown_png(groups: &[Group], out: &Path) -> Result<(), CampaignError> {
    let root = BitMapBackend::new(out, (900, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(out, &e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "touchdown positions, platform frame (plate at x = 0; deck outlined)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(-0.4..0.4, -0.7..0.1)
        .map_err(|e| draw_err(out, &e))?;
    chart
        .configure_mesh()
        .x_desc("y, right [m]")
        .light_line_style(TRANSPARENT)
        .y_desc("x, forward [m]")
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| draw_err(out, &e))?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![
                (-DECK_HALF_WIDTH_M, DECK_X_M.0),
                (DECK_HALF_WIDTH_M, DECK_X_M.0),
                (DECK_HALF_WIDTH_M, DECK_X_M.1),
                (-DECK_HALF_WIDTH_M, DECK_X_M.1),
                (-DECK_HALF_WIDTH_M, DECK_X_M.0),
            ],
            BLACK.stroke_width(2),
        )))
        .map_err(|e| draw_err(out, &e))?;
    for (k, g) in groups.iter().enumerate() {
        let c = colour(k);
        chart
            .draw_series(
                g.runs
                    .iter()
                    .filter(|r| r.outcome == RunOutcome::Landed)
                    .filter_map(|r| r.outcome_offset_plat_m)
                    .map(|o| Circle::new((o[1], o[0]), 3, c.mix(0.6).filled())),
            )
            .map_err(|e| draw_err(out, &e))?
            .label(g.label.clone())
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| draw_err(out, &e))?;
    root.present().map_err(|e| draw_err(out, &e))
}

/// Writes the report for `files` into `out_dir`; returns the written paths.
pub fn write_report(files: &[PathBuf], out_dir: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    load_font().map_err(|e| CampaignError::Config(e.to_string()))?;
    let groups = read_groups(files)?;
    if groups.iter().all(|g| g.runs.is_empty()) {
        return Err(CampaignError::Config("no runs in the given files".into()));
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|e| CampaignError::Config(format!("{}: {e}", out_dir.display())))?;
    let paths = [
        out_dir.join("success.png"),
        out_dir.join("landing_times.png"),
        out_dir.join("touchdown.png"),
        out_dir.join("report.md"),
    ];
    success_png(&groups, &paths[0])?;
    landing_times_png(&groups, &paths[1])?;
    touchdown_png(&groups, &paths[2])?;
    std::fs::write(&paths[3], markdown(&groups))
        .map_err(|e| CampaignError::Config(format!("{}: {e}", paths[3].display())))?;
    Ok(paths.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(seed: u64, landed: bool, t: f64, x: f64) -> String {
        let outcome = if landed { "landed" } else { "crashed" };
        let extra = if landed {
            format!(",\"landing_time_s\":{t},\"outcome_offset_plat_m\":[{x},0.01,-0.05]")
        } else {
            String::new()
        };
        format!(
            "{{\"seed\":{seed},\"outcome\":\"{outcome}\",\"controller\":\"turbulent\",\
             \"max_tracking_error_m\":0.1,\"solver_failures\":0,\"replans\":10,\"detections\":5,\
             \"frames\":100,\"gps_fixes\":4,\"sim_time_s\":10.0,\"wall_s\":2.0,\
             \"setpoint_hash\":\"0\",\"setpoints\":1000{extra}}}\n"
        )
    }

    #[test]
    fn given_two_campaign_files_when_reported_then_pngs_and_table_are_written() {
        // Given two JSON-line files (2 runs, 1 landed; 3 runs, 3 landed)
        let dir = std::env::temp_dir().join(format!("dynland-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.jsonl");
        let b = dir.join("b.jsonl");
        std::fs::write(&a, line(0, true, 2.0, -0.38) + &line(1, false, 0.0, 0.0)).unwrap();
        std::fs::write(
            &b,
            line(0, true, 3.0, -0.30) + &line(1, true, 4.0, -0.35) + &line(2, true, 5.0, -0.40),
        )
        .unwrap();
        // When the report is written
        let out = dir.join("report");
        let paths = write_report(&[a, b], &out).unwrap();
        // Then every figure is a non-trivial PNG and the table has both groups' figures.
        for p in &paths[..3] {
            let bytes = std::fs::read(p).unwrap();
            assert!(bytes.len() > 1000, "{}", p.display());
            assert_eq!(&bytes[1..4], b"PNG", "{}", p.display());
        }
        let md = std::fs::read_to_string(&paths[3]).unwrap();
        assert!(md.contains("| a | 2 | 1 (50.0 %) |"), "{md}");
        assert!(md.contains("| b | 3 | 3 (100.0 %) |"), "{md}");
        assert!(md.contains("| 4.00 / "), "median of 3, 4, 5 s: {md}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn given_no_runs_then_report_refuses_with_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("dynland-report-empty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("empty.jsonl");
        std::fs::write(&f, "").unwrap();
        let e = write_report(&[f], &dir.join("out")).unwrap_err();
        assert!(e.to_string().contains("no runs"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
