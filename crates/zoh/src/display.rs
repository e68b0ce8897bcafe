//! Numbers in messages ([`recede_linalg::display::Num`]).
pub(crate) use recede_linalg::display::Num;
