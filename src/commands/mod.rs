//! Subcommands of `recede`.
pub mod args;
pub mod lesson;
