//! Floats in JSON reports: serde_json writes NaN and ±∞ as `null`, and these read a
//! `null` back as NaN. Below both the metrics and the reports that carry them.

use serde::{Deserialize, Deserializer};

/// Reads a float that JSON may hold as `null` (serde_json writes NaN and ±∞ as
/// `null`), giving NaN for `null`.
pub fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`f64_or_nan`] for fixed arrays.
pub fn f64s_or_nan<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    let v = Vec::<Option<f64>>::deserialize(d)?;
    let n = v.len();
    let v: [Option<f64>; N] = v
        .try_into()
        .map_err(|_| serde::de::Error::invalid_length(n, &"an array of the field's length"))?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}
