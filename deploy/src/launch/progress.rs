//! Progress of a run on the console.

use std::io::IsTerminal;

/// A progress bar on a terminal, a plain line every 10 s otherwise.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    total: f64,
    last_line: std::cell::Cell<f64>,
    quiet: bool,
}

impl Progress {
    /// A bar for a run of `total` s (0: until stopped, a spinner).
    pub fn new(total: f64, quiet: bool) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let bar = if total > 0.0 {
                indicatif::ProgressBar::new((total * 10.0) as u64)
            } else {
                indicatif::ProgressBar::new_spinner()
            };
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {msg}",
            ) {
                bar.set_style(style);
            }
            bar
        });
        Self {
            bar,
            total,
            last_line: std::cell::Cell::new(0.0),
            quiet,
        }
    }

    /// Shows scenario time `t`.
    pub fn set(&self, t: f64) {
        match &self.bar {
            Some(bar) => {
                bar.set_position((t.max(0.0) * 10.0) as u64);
                bar.set_message(format!("t = {t:.1} s"));
            }
            None if !self.quiet && t - self.last_line.get() >= 10.0 => {
                self.last_line.set(t);
                if self.total > 0.0 {
                    crate::errln!("wmr run: t = {t:.0} s of {:.0} s", self.total);
                } else {
                    crate::errln!("wmr run: t = {t:.0} s");
                }
            }
            None => {}
        }
    }

    /// Clears the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
