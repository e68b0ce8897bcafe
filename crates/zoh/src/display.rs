//! Numbers in messages: short, whatever their magnitude.
use std::fmt;

/// An `f64` as a message shows it: plain decimals between 1e-4 and 1e6 (`0.005`, `1500`),
/// scientific notation outside (`1e300`, `2.5e-9`), where `{}` would print every digit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Num(pub(crate) f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let magnitude = self.0.abs();
        if self.0.is_finite() && magnitude != 0.0 && !(1e-4..1e6).contains(&magnitude) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Num;

    #[test]
    fn numbers_are_short_at_every_magnitude() {
        assert_eq!(Num(0.005).to_string(), "0.005");
        assert_eq!(Num(1500.0).to_string(), "1500");
        assert_eq!(Num(1e300).to_string(), "1e300");
        assert_eq!(Num(-2.5e-9).to_string(), "-2.5e-9");
        assert_eq!(Num(0.0).to_string(), "0");
        assert_eq!(Num(f64::NAN).to_string(), "NaN");
        assert_eq!(Num(f64::NEG_INFINITY).to_string(), "-inf");
    }
}
