//! Errors of the tracker.

/// Errors while setting up or running a tracker.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    #[error("{what}: {message}")]
    Setting { what: &'static str, message: String },
    /// The reference does not reach the end of this step's horizon.
    #[error(
        "step {step} needs reference nodes up to {needed}, but the reference has nodes 0 … {last}: \
         push more samples (push_reference) or replace the reference before this step"
    )]
    ReferenceTooShort {
        step: usize,
        needed: usize,
        last: usize,
    },
    /// A run stopped before its last step (divergence, a failed step, an interruption).
    #[error("{}", .0.message)]
    Stopped(Box<crate::Stopped>),
    #[error(transparent)]
    Dynamics(#[from] recede_robot::DynamicsError),
    #[error(transparent)]
    Mpc(#[from] recede_mpc::MpcError),
    #[error(transparent)]
    Zoh(#[from] recede_zoh::ZohError),
}
