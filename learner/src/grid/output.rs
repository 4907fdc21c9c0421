//! A report's files in the grid folder: `report.md` and `table.json` ([`super::report`]) and
//! the figures ([`super::figures`]). Above both, so that neither imports the other back.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::cell;
use super::figures;
use super::report::{self, Report};

/// Where [`write()`] put the report.
#[derive(Debug, Clone)]
pub struct Written {
    pub markdown: PathBuf,
    pub table: PathBuf,
    pub figures: Vec<PathBuf>,
}

/// Writes `report.md`, `table.json`, `curves.png` (Fig. 3 style) and `final.png` (Fig. 4
/// style) into the grid folder under `runs_dir` (figures only when some cell is done).
pub fn write(report: &Report, runs_dir: &Path) -> anyhow::Result<Written> {
    let dir = report.grid.dir(runs_dir);
    std::fs::create_dir_all(&dir)?;
    let mut figures = Vec::new();
    let mut links = Vec::new();
    if report.n_done() > 0 {
        let curves = dir.join("curves.png");
        figures::curves(report, &curves).context("cannot draw curves.png")?;
        let finals = dir.join("final.png");
        figures::finals(report, &finals).context("cannot draw final.png")?;
        figures.push(curves);
        figures.push(finals);
        links.push(("curves.png", "evaluation return against environment steps, mean ± 1 std over seeds"));
        links.push(("final.png", "final return per method, mean ± 1 std and each seed"));
    }
    let markdown_path = dir.join("report.md");
    cell::write_atomically(&markdown_path, report::markdown(report, &links).as_bytes())?;
    let table = dir.join("table.json");
    cell::write_atomically(&table, serde_json::to_string_pretty(&report.rows)?.as_bytes())?;
    Ok(Written { markdown: markdown_path, table, figures })
}
