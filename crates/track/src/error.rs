//! Errors of the tracker.

/// Errors while setting up or running a tracker.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    #[error("{what}: {message}")]
    Setting { what: &'static str, message: String },
    #[error(transparent)]
    Dynamics(#[from] recede_robot::DynamicsError),
    #[error(transparent)]
    Mpc(#[from] recede_mpc::MpcError),
    #[error(transparent)]
    Zoh(#[from] recede_zoh::ZohError),
}
