//! Numbers as people read them, in refusals, console lines and reports.
//!
//! Rust prints an `f64` in full positional notation: `1e308` becomes a 309-digit
//! integer, `{:.3}` of it the same plus `.000`, and `1e-12` with `{:.3}` reads `0.000`.
//! [`Num`] prints ordinary magnitudes as before (with the precision asked for, if any)
//! and switches to scientific notation outside `[1e-3, 1e6)`, so a hostile or mistyped
//! value is shown as what it is (`1.000e308`), in one short line.

use std::fmt;

/// An `f64` shown readably: `format!("{:.3}", Num(x))`. Non-finite values print as
/// `NaN`, `inf` and `-inf`; zero and magnitudes in `[1e-3, 1e6)` positionally (with the
/// formatter's precision if one is given, else the shortest form that round-trips);
/// others in scientific notation with three decimals (or the formatter's precision).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        let a = x.abs();
        let text = if x.is_nan() {
            "NaN".to_string()
        } else if x.is_infinite() {
            if x > 0.0 { "inf" } else { "-inf" }.to_string()
        } else if a != 0.0 && !(1e-3..1e6).contains(&a) {
            format!("{:.*e}", f.precision().unwrap_or(3), x)
        } else if let Some(p) = f.precision() {
            format!("{x:.p$}")
        } else {
            format!("{x}")
        };
        // `pad` would cut the text to the precision (it reads it as a string's); a
        // width right-aligns, as it does for numbers.
        match f.width() {
            Some(w) => write!(f, "{text:>w$}"),
            None => f.write_str(&text),
        }
    }
}

/// A `pct_dev` figure as printed in tables and on the console: `–` where it is
/// undefined (a reference that does not vary, so its range is 0; JSON has `null`),
/// else as [`Num`] with the formatter's precision and width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PctDev(pub f64);

impl fmt::Display for PctDev {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_finite() {
            return fmt::Display::fmt(&Num(self.0), f);
        }
        match f.width() {
            Some(w) => write!(f, "{:>w$}", "–"),
            None => f.write_str("–"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Num, PctDev};

    #[test]
    fn an_undefined_pct_dev_prints_as_a_dash() {
        assert_eq!(format!("{:>9.3}", PctDev(f64::NAN)), "        –");
        assert_eq!(format!("{:.2}", PctDev(f64::NAN)), "–");
        assert_eq!(format!("{:>9.3}", PctDev(19.5372)), "   19.537");
    }

    #[test]
    fn huge_and_tiny_values_print_in_scientific_notation() {
        assert_eq!(format!("{:.3}", Num(1e308)), "1.000e308");
        assert_eq!(format!("{}", Num(-1e308)), "-1.000e308");
        assert_eq!(format!("{:.3}", Num(2.5e-9)), "2.500e-9");
        assert_eq!(format!("{:.1}", Num(f64::MAX)), "1.8e308");
        assert!(format!("{}", Num(f64::MIN_POSITIVE)).len() < 12);
    }

    #[test]
    fn ordinary_values_print_as_before() {
        assert_eq!(format!("{:.3}", Num(30.0)), "30.000");
        assert_eq!(format!("{}", Num(0.25)), "0.25");
        assert_eq!(format!("{}", Num(0.0)), "0");
        assert_eq!(format!("{:.2}", Num(-999_999.0)), "-999999.00");
        assert_eq!(format!("{}", Num(f64::NAN)), "NaN");
        assert_eq!(format!("{}", Num(f64::NEG_INFINITY)), "-inf");
        assert_eq!(format!("{:8.2}", Num(1.5)), "    1.50");
    }
}
