//! recede-robot: robot models for receding-horizon control.
//!
//! From a URDF to the time-varying discrete models an MPC needs, without Python:
//!
//! - [`urdf`]: urdf-rs reads the URDF into a [`RobotModel`] (moving joints in Pinocchio's
//!   order, limits, inertias), with a typed [`RobotError`] for every malformed or physically
//!   impossible input; [`registry`] maps robot names to URDFs, locked joints, home postures
//!   and default references (`robots/registry.toml`).
//! - [`Dynamics`]: the backend trait (`ABA`, `RNEA`, `M`, `C`, `g`, the continuous
//!   linearization, `integrate`/`difference` in the tangent space). Implemented natively by
//!   [`LessonJoint`] (the lesson's double integrator) and [`PlanarTwoLink`] (closed form), and
//!   by the Pinocchio bridge (`recede-pinocchio`).
//! - [`trajectory`]: nominal trajectories and references inside the limits;
//!   [`linearization`]: `(A_k, B_k, d_k)` along a nominal; [`simulate`]: RK4 of the nonlinear
//!   flow, optionally with joint friction (the loop plant built on it is
//!   `recede_track::RobotPlant`).
//!
//! # Equations
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + g(q) = τ,          x = [q; v],  v = q̇,  u = τ
//! ẋ = f(x, u) = [v; ABA(q, v, τ)]
//! Ac = [[0, I], [∂q̈/∂q, ∂q̈/∂v]],  Bc = [[0], [M⁻¹(q*)]]      at (q*, v*, τ*)
//! τ*_k = RNEA(q*_k, v*_k, a*_k)
//! A_k = e^{Ac_k Ts},  B_k = ∫₀^Ts e^{Ac_k s} ds Bc_k               (recede-zoh)
//! d_k = Φ_Ts(x*_k, τ*_k) ⊖ x*_{k+1}                                 (discrete defect)
//! δx_{k+1} ≈ A_k δx_k + B_k δu_k + d_k,   δx = x ⊖ x*,  δu = u − τ*
//! ```
//!
//! # Notation
//!
//! | symbol | code | meaning |
//! |---|---|---|
//! | `nq`, `nv` | `Dynamics::nq`, `Dynamics::nv` | configuration and tangent dimensions (continuous joints: 2 and 1) |
//! | `q ⊕ δq`, `q₁ ⊖ q₀` | `integrate`, `difference` | moves in the tangent space |
//! | `θ` | `NominalTrajectory::theta` | joint coordinates: one angle (or distance) per joint |
//! | `Φ_Ts` | [`simulate::rk4_step`] | one control period of the nonlinear flow, input held |
//! | `(A_k, B_k, d_k)` | [`recede_zoh::Stage`] | stage `k` of the LTV model |
pub use nalgebra;

pub mod display;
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

pub use dynamics::{ContinuousLinearization, Dynamics, MAX_DOF};
pub use error::{DynamicsError, RobotError};
pub use joint1dof::LessonJoint;
pub use linearization::{linearize_stage, linearize_trajectory, LinearizedTrajectory};
pub use model::{Inertial, Joint, JointKind, JointLimits, Link, Placement, RobotModel};
pub use planar2::PlanarTwoLink;
pub use registry::{NativeModel, Registry, RobotEntry};
pub use trajectory::{JointPath, MinimumJerk, NominalTrajectory, SampledPath, Sinusoid};
pub use urdf::{LimitOverride, LoadOptions};
