//! Numbers as error messages print them. A value refused for being out of range is
//! often huge (`1e300` printed by `{}` is 301 digits), so messages print it through
//! [`compact`]: ordinary magnitudes as Rust writes them, very large or very small ones
//! in scientific notation with at most five significant digits.

use std::fmt;

/// Magnitudes from this up print in scientific notation.
const LARGE: f64 = 1e6;
/// Non-zero magnitudes below this print in scientific notation.
const SMALL: f64 = 1e-4;

/// A float (f32 or f64) that displays compactly: `1e30`, `-2.5e-7`, `1.2346e300`,
/// `0.25`, `NaN`.
#[derive(Debug, Clone, Copy)]
pub struct Compact<T>(pub T);

/// `value` for an error message; see [`Compact`].
pub fn compact<T>(value: T) -> Compact<T> {
    Compact(value)
}

impl<T> fmt::Display for Compact<T>
where
    T: Copy + Into<f64> + fmt::Display + fmt::LowerExp,
{
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let magnitude = self.0.into().abs();
        if !magnitude.is_finite() || magnitude == 0.0 || (SMALL..LARGE).contains(&magnitude) {
            return write!(f, "{}", self.0);
        }
        // The shortest form that reads back as the value (in its own type, so an f32
        // 1e30 is `1e30`, not its f64 widening), unless five digits say it shorter.
        let exact = format!("{:e}", self.0);
        let rounded = format!("{:.4e}", self.0);
        let rounded = match rounded.split_once('e') {
            Some((mantissa, exponent)) => {
                let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
                format!("{mantissa}e{exponent}")
            }
            None => rounded,
        };
        f.write_str(if rounded.len() < exact.len() {
            &rounded
        } else {
            &exact
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_and_tiny_values_print_in_scientific_notation_and_others_as_usual() {
        assert_eq!(compact(1e30f32).to_string(), "1e30");
        assert_eq!(compact(1e300f64).to_string(), "1e300");
        assert_eq!(compact(-1e20f64).to_string(), "-1e20");
        assert_eq!(compact(1.234_567_89e30f64).to_string(), "1.2346e30");
        assert_eq!(compact(2.5e-7f64).to_string(), "2.5e-7");
        assert_eq!(compact(1e6f32).to_string(), "1e6");
        assert_eq!(compact(999_999.5f64).to_string(), "999999.5");
        assert_eq!(compact(0.25f32).to_string(), "0.25");
        assert_eq!(compact(-3.0f64).to_string(), "-3");
        assert_eq!(compact(0.0f64).to_string(), "0");
        assert_eq!(compact(f64::NAN).to_string(), "NaN");
        assert_eq!(compact(f32::INFINITY).to_string(), "inf");
        assert_eq!(compact(1e30f32 as f64).to_string(), "1e30");
        assert_eq!(compact(f64::MAX).to_string(), "1.7977e308");
    }
}
