//! The `*.hgrm` files a realtime run leaves: HdrHistogram's percentile distributions,
//! read for `latency.png`.

use anyhow::{Context, Result, anyhow};
use std::path::{Path, PathBuf};

/// One `.hgrm` file: `(percentile, value in µs)` rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Hgrm {
    /// The histogram's name (the file stem).
    pub name: String,
    /// `(percentile in [0, 1], value µs)`, in file order.
    pub rows: Vec<(f64, f64)>,
}

/// Parses HdrHistogram's percentile-distribution text (lines of value, percentile,
/// total count and 1/(1−percentile); `#` lines and the header are skipped).
pub fn parse_hgrm(name: &str, text: &str) -> Hgrm {
    let rows = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let value = f.next()?.parse::<f64>().ok()?;
            let q = f.next()?.parse::<f64>().ok()?;
            (value.is_finite() && (0.0..=1.0).contains(&q)).then_some((q, value))
        })
        .collect();
    Hgrm {
        name: name.to_string(),
        rows,
    }
}

/// Every non-empty `*.hgrm` file of `dir`, by file name.
pub(super) fn read_hgrms(dir: &Path) -> Result<Vec<Hgrm>> {
    let mut out = Vec::new();
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "hgrm") && p.is_file())
        .collect();
    paths.sort();
    for p in paths {
        let name = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let text = wmr_runtime::files::read_text(&p, 16 << 20)
            .map_err(|e| anyhow!("{}: {e}", p.display()))?;
        let h = parse_hgrm(&name, &text);
        if !h.rows.is_empty() {
            out.push(h);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hgrm_rows_are_read_and_comments_skipped() {
        let text = "       Value     Percentile TotalCount 1/(1-Percentile)\n\n\
                    \x20     50.000 0.000000000000          1           1.00\n\
                    \x20    120.500 0.990000000000         99         100.00\n\
                    \x20   9000.000 1.000000000000        100\n\
                    #[Mean    =       60.000, StdDeviation   =        5.000]\n";
        let h = parse_hgrm("e2e", text);
        assert_eq!(h.rows, vec![(0.0, 50.0), (0.99, 120.5), (1.0, 9000.0)]);
    }
}
