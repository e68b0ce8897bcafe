//! recede-pinocchio: rigid-body dynamics of fixed-base arms from Pinocchio (PyPI package
//! `pin`) through an embedded CPython (pyo3), behind [`recede_robot::Dynamics`].
//!
//! ```no_run
//! use recede_pinocchio::{example_robot_data_file, PinocchioModel};
//! use recede_robot::Dynamics;
//!
//! let urdf = example_robot_data_file("panda_description/urdf/panda.urdf")?;
//! let locked = [("panda_finger_joint1".to_string(), 0.0), ("panda_finger_joint2".to_string(), 0.0)];
//! let mut panda = PinocchioModel::from_urdf(&urdf, &locked)?;
//! let q = panda.neutral();
//! let v = recede_pinocchio::nalgebra::DVector::zeros(panda.nv());
//! let tau = panda.gravity(&q)?; // hold the arm still
//! let lin = panda.linearize(&q, &v, &tau)?; // Ac, Bc, f
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Equations
//!
//! The dynamics `M(q) q̈ + C(q, q̇) q̇ + g(q) = τ` in state form `ẋ = f(x, u) = [v; ABA(q, v, τ)]`,
//! `x = [q; v]`, `u = τ`. At a point `(q*, v*, τ*)` Pinocchio's `computeABADerivatives` gives
//! `∂q̈/∂q`, `∂q̈/∂v` (derivatives in the tangent space: `q = q* ⊕ δq`) and `M⁻¹(q*)` (upper
//! triangle only: the bridge copies it onto the lower one), and
//!
//! ```text
//! Ac = [[0, I], [∂q̈/∂q, ∂q̈/∂v]]   (2nv × 2nv)
//! Bc = [[0], [M⁻¹(q*)]]            (2nv × nv)
//! f  = [v*; ABA(q*, v*, τ*)]       (2nv)
//! ```
//!
//! so that `δẋ ≈ Ac δx + Bc δu + f` (the caller subtracts `ẋ*` to get the affine term `c`).
//! Where the point is given by its acceleration, `τ* = RNEA(q*, v*, a*)` (a nominal
//! trajectory), [`PinocchioModel::linearize_at_acceleration_point_into`] gets the same
//! blocks from the inverse-dynamics derivatives (`computeRNEADerivatives`, no forward
//! dynamics):
//!
//! ```text
//! ∂q̈/∂q = −M⁻¹ ∂τ/∂q,   ∂q̈/∂v = −M⁻¹ ∂τ/∂v,   M⁻¹ = L⁻ᵀL⁻¹ (M = ∂τ/∂a = LLᵀ),   f = [v*; a*]
//! ```
//!
//! (the derivatives of `q̈ = M⁻¹(τ − h(q, v))` at fixed `τ`). The two agree to `8·κ(M)·u` on
//! every arm tested; `computeRNEADerivatives` needs no forward-dynamics pass, so it is the
//! cheaper Pinocchio call (`cargo bench -p recede-pinocchio --bench bridge` compares them).
//! `M` comes from `crba` (symmetrized the same way), `C` from `computeCoriolisMatrix`
//! (`Ṁ = C + Cᵀ`, so `Ṁ − 2C` is skew-symmetric), `g` from `computeGeneralizedGravity`,
//! `τ = RNEA(q, v, a)` from `rnea` and `q̈ = ABA(q, v, τ)` from `aba`.
//!
//! Configurations live on the joints' Lie groups and are handled natively (no Python):
//!
//! ```text
//! revolute, prismatic (nq = nv = 1):   q ⊕ δ = q + δ           q1 ⊖ q0 = q1 − q0
//! continuous (nq = 2, nv = 1), q = (cos θ, sin θ):
//!   q ⊕ δ = R(δ) q / ‖R(δ) q‖          q1 ⊖ q0 = atan2(c0 s1 − s0 c1, c0 c1 + s0 s1) ∈ (−π, π]
//! ```
//!
//! (Pinocchio's `RUBX/RUBY/RUBZ` joints; it renormalizes with the first-order factor
//! `(3 − ‖·‖²)/2` and takes the SO(2) log from the trace, which agree with the above to
//! rounding on unit inputs.) Other joint types are rejected: fixed-base arms only.
//!
//! # Notation
//!
//! | symbol | meaning | size |
//! |---|---|---|
//! | `nq`, `nv` | configuration / tangent dimension (`nq = nv +` number of continuous joints) | |
//! | `q`, `v = q̇`, `a = q̈` | configuration, velocity, acceleration | `nq`, `nv`, `nv` |
//! | `τ` (`tau`) | joint torques (`nu = nv`, fully actuated) | `nv` |
//! | `M(q)`, `M⁻¹` | joint-space inertia, its inverse | `nv × nv` |
//! | `C(q, v)`, `g(q)` | Coriolis matrix, generalized gravity | `nv × nv`, `nv` |
//! | `Ac`, `Bc`, `f` | continuous linearization (above) | `2nv × 2nv`, `2nv × nv`, `2nv` |
//! | `L` | Cholesky factor of `M` | `nv × nv` |
//! | `κ(M)`, `u` | condition number of `M`, unit roundoff `2⁻⁵³` | |
//! | `⊕`, `⊖` | `integrate`, `difference` | |
//! | `n` | number of points in a batch | |
//!
//! # Batches
//!
//! One Python call per batch (a horizon, a trajectory): `linearize_batch_arrays`,
//! `rnea_batch_arrays`, `aba_batch_arrays`, `mass_matrix_batch`, `coriolis_batch`,
//! `gravity_batch`, and the [`Dynamics`](recede_robot::Dynamics) overrides
//! `linearize_batch` and `rnea_batch`. Batch inputs are matrices whose column `k` is point
//! `k`: the column-major `nq × n` matrix has exactly the memory of the row-major `(n, nq)`
//! NumPy array, so nothing is reordered. Arrays cross as NumPy (rust-numpy), never as
//! Python lists. Batch results are bitwise equal to per-point results.
//!
//! The control loop's per-step call is [`PinocchioModel::linearize_point_into`] (the
//! `Dynamics::linearize_into` override): it writes `q`, `v`, `τ` into three NumPy arrays
//! the model keeps, and reads Pinocchio's results (C-contiguous views into `data`) in place
//! into the caller's `Ac`, `Bc`, `f`, so no input array and no Rust matrix is allocated.
//! The tracker's stages call [`PinocchioModel::linearize_at_acceleration_point_into`] (the
//! `Dynamics::linearize_at_acceleration_into` override) the same way; `data.M` comes back
//! in Fortran order and is read in place too. Panda, one point (criterion, see
//! `benches/bridge.rs`): the ABA path and the inverse-dynamics path.
//!
//! # Threads
//!
//! A model is `Send`. [`PinocchioModel::duplicate`] gives a second instance with the same
//! `pin.Model` and a `pin.Data` of its own (same bits) for another thread, as the tracker's
//! prefetch thread uses it. Every call holds the GIL, so two threads take turns inside
//! Pinocchio; Rust work between the calls runs in parallel.
//!
//! # Python environment
//!
//! The interpreter is embedded once per process and never finalized; the first bridge call
//! sets it up ([`python_environment`]) and the outcome, success or error, is remembered.
//! The venv is, in this order:
//!
//! 1. `$VIRTUAL_ENV` if set (then it is the only candidate: no silent fallback),
//! 2. else `$RECEDE_VENV` if set (likewise),
//! 3. else the workspace's `.venv` (located at compile time from this crate's directory),
//! 4. else `./.venv`.
//!
//! Its `site-packages` for the embedded Python version is added with `site.addsitedir`, which
//! runs the `.pth` files through which `pin` (installed under `cmeel.prefix`) reaches
//! `sys.path`. Unless its `pyvenv.cfg` says `include-system-site-packages = true`, the base
//! interpreter's and the user's site-packages are removed from `sys.path`, as the venv's own
//! interpreter would. The bridge's Python side, `python/recede_pin.py`, is compiled into the
//! binary. Make the first call from a thread that is not attached to Python.
//!
//! Inside a Python that is already running (the `recede` Python package, whose native module
//! uses this crate), no venv is looked up: `pin` and NumPy are imported from that
//! interpreter's `sys.path` as it is, and a package missing there is `HostPackageMissing`,
//! which names the `pip install` for that interpreter.
//!
//! # Errors
//!
//! [`PinocchioError`], every message with its fix:
//!
//! - `VenvNotFound { tried }`: run `make venv` or set `VIRTUAL_ENV`;
//! - `SitePackagesNotFound { venv, python, found }`: the venv is for another Python version;
//! - `PackageMissing { package, venv, detail }`: `pip install -r python/requirements.txt`
//!   (Pinocchio's PyPI name is `pin`);
//! - `HostPackageMissing { package, python, detail }`: `python -m pip install pin==4.1.0`
//!   (the project's pin) for the interpreter that imported `recede`;
//! - `WrongPackage { package, found }`: `import pinocchio` is the unrelated PyPI `pinocchio`;
//! - `Python { context, message }`: a Python/Pinocchio exception (bad URDF path or content, …),
//!   with the traceback's last line;
//! - `UnsupportedJoint`, `UnknownJoint`, `DuplicateLock`: model loading and locks;
//! - `JointCountMismatch`, `JointMismatch`, `JointKindMismatch`: the URDF model (urdf-rs) and
//!   Pinocchio disagree on the moving joints;
//! - `DimensionMismatch`, `NonFinite`: bad input, checked before Python is called;
//!   `NonFiniteResult`: Pinocchio returned NaN/∞ (the state left the model's domain);
//! - `NotPositiveDefinite { what, pivot }`: Pinocchio's `M(q)` failed its Cholesky
//!   factorization (check the URDF's masses and inertias).
//!
//! Through the [`Dynamics`](recede_robot::Dynamics) trait, single-point
//! `DimensionMismatch`/`NonFinite`/`NonFiniteResult` become their
//! [`DynamicsError`](recede_robot::DynamicsError) twins; everything else travels as
//! `DynamicsError::Backend`, from which `downcast_ref::<PinocchioError>()` recovers it.
//! No panic crosses the FFI boundary and no Python exception unwinds into Rust.
//!
//! # Cost
//!
//! One Python call per point or per batch; inputs cross as NumPy arrays written in place and
//! results are read in place, so Pinocchio's own work dominates a call and a single point
//! costs about what a batch costs per point. `cargo bench -p recede-pinocchio --bench bridge`
//! measures each call on Panda; the figures go to `docs/benchmarks.md`.
pub use nalgebra;

mod calls;
mod convert;
mod dynamics;
mod env;
mod error;
mod model;
mod numerics;

pub use env::{
    call_python_json, example_robot_data_dir, example_robot_data_file, python_environment,
    PythonEnvironment,
};
pub use error::PinocchioError;
pub use model::{JointLayout, PinocchioModel};
