//! How numbers are written into X3D attributes, identically in every LOD of a model.
//!
//! A delta between two LODs can only copy a vertex's text if both files print it the same way,
//! so a model settles on one [`NumberFormat`] for all its LODs. The format is read off the input
//! ([`NumberFormat::detect`]): Blender writes `%.6f`, so its files come back byte for byte.

use std::fmt::Write as _;

/// How coordinates are printed.
///
/// ```
/// use tower_delta::lod::number::NumberFormat;
///
/// let mut out = String::new();
/// NumberFormat::Fixed(3).write(&mut out, -0.5);
/// assert_eq!(out, "-0.500");
/// out.clear();
/// NumberFormat::Shortest.write(&mut out, 0.1);
/// assert_eq!(out, "0.1");
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NumberFormat {
    /// A fixed number of decimals, like C's `%.Nf`. Exact for decimal input with at most that
    /// many decimals.
    Fixed(u8),
    /// The shortest text that reads back as the same `f64`.
    Shortest,
}

impl Default for NumberFormat {
    /// Six decimals, what Blender's X3D and OBJ exporters write.
    fn default() -> Self {
        NumberFormat::Fixed(6)
    }
}

/// Beyond this many decimals an `f64` no longer carries the digits, so shortest round-trip is the
/// only exact choice.
const MAX_FIXED_DECIMALS: usize = 12;

impl NumberFormat {
    /// The format that prints every number of `tokens` back as written (up to a leading `+` or
    /// trailing zeros): `Fixed(d)` with `d` the most decimals seen, or `Shortest` if any number
    /// uses an exponent or more than 12 decimals. "As written" holds for numbers of up to 15
    /// significant digits, which an `f64` carries exactly (Blender writes 6 decimals); longer
    /// ones print as the nearest `f64` has them, which reads back to the same value.
    ///
    /// ```
    /// use tower_delta::lod::number::NumberFormat;
    ///
    /// assert_eq!(NumberFormat::detect(["0.5", "-1.250", "3"]), NumberFormat::Fixed(3));
    /// assert_eq!(NumberFormat::detect(["1e-3"]), NumberFormat::Shortest);
    /// ```
    pub fn detect<'a>(tokens: impl IntoIterator<Item = &'a str>) -> NumberFormat {
        let mut decimals = 0usize;
        for token in tokens {
            if token.bytes().any(|b| b == b'e' || b == b'E') {
                return NumberFormat::Shortest;
            }
            if let Some(dot) = token.find('.') {
                decimals = decimals.max(token.len() - dot - 1);
            }
        }
        if decimals > MAX_FIXED_DECIMALS { NumberFormat::Shortest } else { NumberFormat::Fixed(decimals as u8) }
    }

    /// The narrowest format that prints every value exactly: the decimals of each value's
    /// shortest round-trip text.
    ///
    /// ```
    /// use tower_delta::lod::number::NumberFormat;
    /// assert_eq!(NumberFormat::for_values(&[[0.5, -0.037250, 1.0]]), NumberFormat::Fixed(5));
    /// ```
    pub fn for_values(positions: &[[f64; 3]]) -> NumberFormat {
        let mut format = NumberFormat::Fixed(0);
        let mut text = String::new();
        for &value in positions.iter().flatten() {
            text.clear();
            NumberFormat::Shortest.write(&mut text, value);
            format = format.union(NumberFormat::detect([text.as_str()]));
            if format == NumberFormat::Shortest {
                break;
            }
        }
        format
    }

    /// The wider of two formats, so numbers from both print exactly.
    ///
    /// ```
    /// use tower_delta::lod::number::NumberFormat;
    /// assert_eq!(NumberFormat::Fixed(2).union(NumberFormat::Fixed(6)), NumberFormat::Fixed(6));
    /// ```
    pub fn union(self, other: NumberFormat) -> NumberFormat {
        match (self, other) {
            (NumberFormat::Fixed(a), NumberFormat::Fixed(b)) => NumberFormat::Fixed(a.max(b)),
            _ => NumberFormat::Shortest,
        }
    }

    /// Appends `value` to `out`.
    ///
    /// ```
    /// use tower_delta::lod::number::NumberFormat;
    /// let mut out = String::new();
    /// NumberFormat::default().write(&mut out, 0.127759);
    /// assert_eq!(out, "0.127759");
    /// ```
    pub fn write(self, out: &mut String, value: f64) {
        // Writing into a String cannot fail.
        let _ = match self {
            NumberFormat::Fixed(decimals) => write!(out, "{value:.*}", decimals as usize),
            // Rust's `{}` never uses an exponent, which for 1e300 means 301 digits.
            NumberFormat::Shortest if value != 0.0 && !(1e-5..1e15).contains(&value.abs()) => write!(out, "{value:e}"),
            NumberFormat::Shortest => write!(out, "{value}"),
        };
    }
}

/// Appends `value` in decimal.
pub(crate) fn write_int(out: &mut String, value: i64) {
    let _ = write!(out, "{value}");
}

/// Splits an X3D multi-valued field into its tokens: X3D separates values by whitespace and
/// commas alike.
pub(crate) fn tokens(text: &str) -> impl Iterator<Item = &str> {
    text.split(|c: char| c.is_ascii_whitespace() || c == ',').filter(|t| !t.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_prints_blender_text_back() {
        for text in ["-0.037250", "0.127759", "-0.000000", "0.000000", "12.500000", "-1234.567891"] {
            let value: f64 = text.parse().unwrap();
            let mut out = String::new();
            NumberFormat::Fixed(6).write(&mut out, value);
            assert_eq!(out, text);
        }
    }

    #[test]
    fn shortest_round_trips() {
        for value in [0.1, 1e-7, 123456.789, -0.0, 5e300] {
            let mut out = String::new();
            NumberFormat::Shortest.write(&mut out, value);
            assert_eq!(out.parse::<f64>().unwrap().to_bits(), value.to_bits());
        }
    }

    #[test]
    fn tokens_split_on_commas_and_whitespace() {
        assert_eq!(tokens(" 1, 2\t3\n,4 ").collect::<Vec<_>>(), ["1", "2", "3", "4"]);
    }
}
