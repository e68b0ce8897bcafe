//! recede-robot: robot models for receding-horizon control.
//!
//! placeholder: filled in below
pub use nalgebra;

pub mod dynamics;
pub mod error;
pub mod joint1dof;
pub mod linearization;
pub mod model;
pub mod planar2;
pub mod registry;
pub mod simulate;
pub mod trajectory;
pub mod urdf;

pub use dynamics::{ContinuousLinearization, Dynamics};
pub use error::{DynamicsError, RobotError};
pub use joint1dof::LessonJoint;
pub use linearization::{linearize_stage, linearize_trajectory, LinearizedTrajectory};
pub use model::{Inertial, Joint, JointKind, JointLimits, Link, Placement, RobotModel};
pub use planar2::PlanarTwoLink;
pub use registry::{Registry, RobotEntry};
pub use trajectory::{JointPath, MinimumJerk, NominalTrajectory, Sinusoid};
pub use urdf::{LimitOverride, LoadOptions};
