//! Numbers in messages: short, whatever their magnitude.
use std::fmt;

/// An `f64` as a message shows it: plain decimals between 1e-4 and 1e6 (`0.005`, `1500`),
/// scientific notation outside (`1e300`, `2.5e-9`), where `{}` would print every digit.
///
/// ```
/// use recede_linalg::display::Num;
/// assert_eq!(Num(0.005).to_string(), "0.005");
/// assert_eq!(Num(1e300).to_string(), "1e300");
/// assert_eq!(Num(-2.5e-9).to_string(), "-2.5e-9");
/// assert_eq!(Num(f64::INFINITY).to_string(), "inf");
/// // A precision is a number of significant digits.
/// assert_eq!(format!("{:.4}", Num(-109.81957158161666)), "-109.8");
/// assert_eq!(format!("{:.3}", Num(2.0e-7 / 3.0)), "6.67e-8");
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(digits) = f.precision().filter(|_| self.0.is_finite()) {
            let digits = digits.clamp(1, 17);
            let rounded: f64 = format!("{:.*e}", digits - 1, self.0)
                .parse()
                .unwrap_or(self.0);
            return write!(f, "{}", Num(rounded));
        }
        let magnitude = self.0.abs();
        if self.0.is_finite() && magnitude != 0.0 && !(1e-4..1e6).contains(&magnitude) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}
