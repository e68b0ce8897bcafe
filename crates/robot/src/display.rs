//! Numbers in messages: short, whatever their magnitude ([`Num`]).
pub use recede_linalg::display::Num;
