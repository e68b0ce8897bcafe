//! Subcommands of `recede`.
pub mod args;
pub mod bench;
pub mod lesson;
pub mod linearize;
pub mod robot_args;
pub mod robots;
pub mod track;
