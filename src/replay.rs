//! The 3D replay of a run: one self-contained HTML page that animates the arm along the
//! run in Meshcat's viewer, with the URDF's meshes, the reference as a translucent ghost and
//! the end-effector traces of both (`recede track --html`, `recede replay DIR`).
//!
//! The page is built by `replay.py` (Meshcat's scene commands through Pinocchio's visual
//! model, the viewer's script inlined) in the bridge's Python environment; it needs no
//! network to be viewed.
use nalgebra::DVector;
use std::path::Path;

const SOURCE: &str = include_str!("replay.py");

/// What the page holds.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct ReplayInfo {
    /// Size of the page.
    pub bytes: u64,
    /// Keyframes of the animation.
    pub frames: usize,
    /// Whether the URDF's visuals are drawn (else a skeleton of the joints).
    pub meshes: bool,
    /// Seconds the animation plays.
    pub duration: f64,
}

/// Why a replay was not written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    #[error(transparent)]
    Python(#[from] recede_pinocchio::PinocchioError),
    #[error("the replay needs {what}")]
    Input { what: String },
    #[error("cannot write the page: {0}")]
    Write(#[from] std::io::Error),
}

/// The motion to replay: per sample the time, the joint coordinates and the reference.
pub struct Motion<'a> {
    pub t: &'a [f64],
    pub q: &'a [DVector<f64>],
    /// Empty: no reference drawn.
    pub q_ref: &'a [DVector<f64>],
}

/// Writes the replay of `motion` of the arm `robot` (read from `urdf`) to `out`, whole or not
/// at all ([`crate::output::write_whole`]).
pub fn write_html(
    robot: &recede_robot::RobotModel,
    urdf: &Path,
    motion: &Motion<'_>,
    out: &Path,
    title: &str,
) -> Result<ReplayInfo, ReplayError> {
    let rows = |series: &[DVector<f64>]| -> Vec<Vec<f64>> {
        series.iter().map(|x| x.iter().copied().collect()).collect()
    };
    if motion.t.is_empty() || motion.q.len() != motion.t.len() {
        return Err(ReplayError::Input {
            what: format!(
                "one position per sample time (got {} times, {} positions)",
                motion.t.len(),
                motion.q.len()
            ),
        });
    }
    let mut info = None;
    crate::output::write_whole(out, |staging| -> Result<(), ReplayError> {
        let arguments = serde_json::json!({
            "urdf": urdf,
            "joint_names": robot.joint_names(),
            "locked": robot.locked.iter().cloned().collect::<std::collections::BTreeMap<_, _>>(),
            "times": motion.t,
            "q": rows(motion.q),
            "q_ref": (!motion.q_ref.is_empty()).then(|| rows(motion.q_ref)),
            "out": staging,
            "title": title,
        });
        let json = recede_pinocchio::call_python_json(
            SOURCE,
            "src/replay.py",
            "recede_replay",
            "write_replay_html",
            &arguments.to_string(),
        )?;
        info = Some(serde_json::from_str::<ReplayInfo>(&json).map_err(|e| {
            recede_pinocchio::PinocchioError::Python {
                context: "recede_replay.write_replay_html".into(),
                message: format!("unexpected result {json}: {e}"),
            }
        })?);
        Ok(())
    })?;
    let info = info.expect("written only with its info");
    Ok(info)
}
