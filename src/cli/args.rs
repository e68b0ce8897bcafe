//! Parsers for comma-separated flag values.

use recede::track::{
    ConstraintMode, Linearization, Measurement, PlanDefect, Push, QpFormulation, QpSolver,
    ReferenceKind, Solver, Terminal,
};
use recede_robot::display::Num;
use recede_robot::simulate::JointValues;

/// A flag value that names one of `choices` (name, help, value): the library's enums carry
/// no clap derives, so the command line maps names onto them here.
pub fn choice<T: Copy + Send + Sync + 'static>(
    choices: &'static [(&'static str, &'static str, T)],
) -> impl clap::builder::TypedValueParser<Value = T> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    PossibleValuesParser::new(
        choices
            .iter()
            .map(|(name, help, _)| PossibleValue::new(*name).help(*help)),
    )
    .map(move |name| {
        // PossibleValuesParser only lets the listed names through.
        choices
            .iter()
            .find(|(n, _, _)| *n == name)
            .map_or(choices[0].2, |c| c.2)
    })
}

/// The name `choices` give the value `same` picks out (the first entry if none does).
pub fn name_of<T>(
    choices: &'static [(&'static str, &'static str, T)],
    same: impl Fn(&T) -> bool,
) -> &'static str {
    choices
        .iter()
        .find(|(_, _, value)| same(value))
        .map_or(choices[0].0, |c| c.0)
}

pub const TERMINALS: &[(&str, &str, Terminal)] = &[
    ("q", "P = Q, the lesson's listing", Terminal::Q),
    ("dare", "P = the DARE solution", Terminal::Dare),
];
pub const SOLVERS: &[(&str, &str, Solver)] = &[
    (
        "condensed",
        "the lesson's condensed problem: H, F, Cholesky of H; O(N²) build",
        Solver::Condensed,
    ),
    (
        "riccati",
        "backward Riccati recursion of the same problem; O(N)",
        Solver::Riccati,
    ),
];
pub const CONSTRAINTS: &[(&str, &str, ConstraintMode)] = &[
    (
        "urdf",
        "the URDF's limits: effort hard, position and velocity soft",
        ConstraintMode::Urdf,
    ),
    (
        "none",
        "unconstrained: the closed-form solvers",
        ConstraintMode::None,
    ),
];
pub const MEASUREMENTS: &[(&str, &str, Measurement)] = &[
    (
        "position",
        "joint positions only (encoders); velocities estimated",
        Measurement::Position,
    ),
    (
        "state",
        "joint positions and velocities",
        Measurement::State,
    ),
];
/// A QP solver and the form Clarabel is given (the interior point hands over the sparse one).
pub type QpChoice = (QpSolver, QpFormulation);
pub const QP_SOLVERS: &[(&str, &str, QpChoice)] = &[
    (
        "ipm",
        "interior point with one Riccati recursion per Newton step",
        (QpSolver::InteriorPoint, QpFormulation::Sparse),
    ),
    (
        "clarabel",
        "Clarabel on the sparse QP",
        (QpSolver::Clarabel, QpFormulation::Sparse),
    ),
    (
        "clarabel-condensed",
        "Clarabel on the lesson's condensed QP",
        (QpSolver::Clarabel, QpFormulation::Condensed),
    ),
];
pub const REFERENCES: &[(&str, &str, ReferenceKind)] = &[
    (
        "sine",
        "home + a sin(2π f t), a clipped to the joint's range",
        ReferenceKind::Sine,
    ),
    (
        "minjerk",
        "minimum-jerk moves home → home + a → home − a → home",
        ReferenceKind::Minjerk,
    ),
    (
        "step",
        "home, then home + a from --step-time on (at rest)",
        ReferenceKind::Step,
    ),
];
pub const LINEARIZATIONS: &[(&str, &str, Linearization)] = &[
    (
        "nominal",
        "every stage along the reference, once, as it enters the horizon",
        Linearization::Nominal,
    ),
    (
        "rti",
        "real-time iteration: every stage along the last plan shifted by one period, one QP",
        Linearization::Rti,
    ),
    (
        "sqp",
        "RTI's linearization iterated at each new plan until it settles (--sqp-tolerance)",
        Linearization::Sqp {
            tolerance: recede::track::SQP_TOLERANCE,
            max_iterations: recede::track::SQP_MAX_ITERATIONS,
        },
    ),
];

pub const PLAN_DEFECTS: &[(&str, &str, PlanDefect)] = &[
    (
        "exp-euler",
        "the exponential Euler step x̄ ⊕ Γ f the ZOH already has",
        PlanDefect::ExpEuler,
    ),
    (
        "rk4",
        "RK4 of --substeps steps: 4·substeps more calls of the dynamics per stage",
        PlanDefect::Rk4,
    ),
];

/// `JOINT=IMPULSE@TIME` (N·m·s, s) → a [`Push`] ([`Push`]'s `FromStr`).
pub fn parse_push(text: &str) -> Result<Push, String> {
    text.parse()
}

/// `"1,2.5,-3"` → `[1.0, 2.5, -3.0]`; every value must be a finite number.
pub fn parse_list(text: &str) -> Result<Vec<f64>, String> {
    text.split(',')
        .map(|item| {
            let item = item.trim();
            let value: f64 = item
                .parse()
                .map_err(|_| format!("`{item}` is not a number"))?;
            if value.is_finite() {
                Ok(value)
            } else {
                Err(format!("`{item}` is not finite"))
            }
        })
        .collect()
}

/// A comma-separated list of finite numbers as one flag value.
#[derive(Debug, Clone, PartialEq)]
pub struct List(pub Vec<f64>);

/// [`parse_list`] as a [`List`].
pub fn parse_list_value(text: &str) -> Result<List, String> {
    parse_list(text).map(List)
}

/// A finite number.
pub fn parse_finite(text: &str) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("`{text}` is not finite"))
    }
}

/// A finite number > 0.
pub fn parse_positive(text: &str) -> Result<f64, String> {
    let value = parse_finite(text)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(format!("{} must be > 0", Num(value)))
    }
}

/// A finite number ≥ 0.
pub fn parse_non_negative(text: &str) -> Result<f64, String> {
    let value = parse_finite(text)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(format!("{} must be >= 0", Num(value)))
    }
}

/// One value for every joint, or one per joint as `V1,V2,…`, each finite.
pub fn parse_joint_values(text: &str) -> Result<JointValues, String> {
    let values: JointValues = text.parse()?;
    let infinite = values.iter().find(|x| !x.is_finite());
    match infinite {
        Some(x) => Err(format!("{} is not finite", Num(x))),
        None => Ok(values),
    }
}

/// [`parse_joint_values`], each value `>= 0`.
pub fn parse_joint_values_non_negative(text: &str) -> Result<JointValues, String> {
    let values = parse_joint_values(text)?;
    match values.first_invalid() {
        Some(x) => Err(format!("{} must be >= 0", Num(x))),
        None => Ok(values),
    }
}

/// A joint friction flag's value: numbers ([`parse_joint_values_non_negative`]), or `urdf`
/// for each joint's `<dynamics>` value in the robot's URDF.
#[derive(Debug, Clone, PartialEq)]
pub enum JointSource {
    Values(JointValues),
    Urdf,
}

impl JointSource {
    /// The values, or those `pick` takes from each moving joint of `model`.
    pub fn resolve(
        &self,
        model: &recede_robot::RobotModel,
        pick: impl Fn(&recede_robot::Joint) -> f64,
    ) -> JointValues {
        match self {
            Self::Values(values) => values.clone(),
            Self::Urdf => JointValues::from_joints(model.joints.iter().map(pick)),
        }
    }
}

/// [`JointSource`] from `urdf` or numbers.
pub fn parse_joint_source(text: &str) -> Result<JointSource, String> {
    if text.trim() == "urdf" {
        return Ok(JointSource::Urdf);
    }
    parse_joint_values_non_negative(text).map(JointSource::Values)
}

/// A whole number ≥ 0 that fits a `usize`.
fn parse_whole(text: &str) -> Result<usize, String> {
    text.trim().parse().map_err(|e: std::num::ParseIntError| {
        if *e.kind() == std::num::IntErrorKind::PosOverflow {
            format!("`{text}` is too large")
        } else {
            format!("`{text}` is not a whole number")
        }
    })
}

/// An integer ≥ 1.
pub fn parse_horizon(text: &str) -> Result<usize, String> {
    let value = parse_whole(text)?;
    if value >= 1 {
        Ok(value)
    } else {
        Err("the horizon must be >= 1".to_string())
    }
}

/// A whole number ≥ 1.
pub fn parse_count(text: &str) -> Result<usize, String> {
    let value = parse_whole(text)?;
    if value >= 1 {
        Ok(value)
    } else {
        Err("must be >= 1".to_string())
    }
}

/// Largest `--substeps`: the simulation's own bound.
pub use recede_robot::simulate::MAX_SUBSTEPS;

/// A whole number in `1..=MAX_SUBSTEPS` (RK4 steps per control period).
pub fn parse_substeps(text: &str) -> Result<usize, String> {
    let value = parse_count(text)?;
    if value <= MAX_SUBSTEPS {
        Ok(value)
    } else {
        Err(format!(
            "{value} is more than {MAX_SUBSTEPS} RK4 steps per period; use at most {MAX_SUBSTEPS} (the default 4 suits Ts = 5 ms)"
        ))
    }
}

/// Exactly `n` finite numbers.
pub fn parse_exact<const N: usize>(text: &str) -> Result<[f64; N], String> {
    let values = parse_list(text)?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("expected {N} comma-separated values, got {}", v.len()))
}

/// Exactly two finite numbers, e.g. `q,qdot`.
pub fn parse_pair(text: &str) -> Result<[f64; 2], String> {
    parse_exact::<2>(text)
}

/// Two values ≥ 0 (diagonal weights).
pub fn parse_weight_pair(text: &str) -> Result<[f64; 2], String> {
    let pair = parse_pair(text)?;
    match pair.iter().find(|w| **w < 0.0) {
        None => Ok(pair),
        Some(w) => Err(format!(
            "weights must be >= 0 (a diagonal weight matrix is positive semidefinite), got {}",
            Num(*w)
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The parsers' errors are the messages clap prints after the flag: each is checked whole.

    #[test]
    fn lists_parse_finite_numbers_and_name_the_bad_item() {
        assert_eq!(parse_list("1, -2.5,3"), Ok(vec![1.0, -2.5, 3.0]));
        assert_eq!(parse_list_value("0.5"), Ok(List(vec![0.5])));
        assert_eq!(parse_list("1,NaN"), Err("`NaN` is not finite".to_string()));
        assert_eq!(parse_list("inf"), Err("`inf` is not finite".to_string()));
        assert_eq!(parse_list("1,,2"), Err("`` is not a number".to_string()));
        assert_eq!(parse_list("1, x"), Err("`x` is not a number".to_string()));
    }

    #[test]
    fn pairs_need_exactly_two_values() {
        assert_eq!(parse_pair(" 0.5, -1"), Ok([0.5, -1.0]));
        assert_eq!(
            parse_pair("1,2,3"),
            Err("expected 2 comma-separated values, got 3".to_string())
        );
        assert_eq!(
            parse_pair("1"),
            Err("expected 2 comma-separated values, got 1".to_string())
        );
        assert_eq!(parse_weight_pair("10,1"), Ok([10.0, 1.0]));
        assert_eq!(
            parse_weight_pair("1,-1"),
            Err(
                "weights must be >= 0 (a diagonal weight matrix is positive semidefinite), got -1"
                    .to_string()
            )
        );
        assert_eq!(
            parse_weight_pair("1,a"),
            Err("`a` is not a number".to_string())
        );
    }

    #[test]
    fn scalars_check_their_range() {
        assert_eq!(parse_finite(" -3.5 "), Ok(-3.5));
        assert_eq!(
            parse_finite("1e400"),
            Err("`1e400` is not finite".to_string())
        );
        assert_eq!(
            parse_finite("abc"),
            Err("`abc` is not a number".to_string())
        );
        assert_eq!(parse_positive("0.02"), Ok(0.02));
        assert_eq!(parse_positive("0"), Err("0 must be > 0".to_string()));
        assert_eq!(parse_positive("-1"), Err("-1 must be > 0".to_string()));
        assert_eq!(parse_non_negative("0"), Ok(0.0));
        assert_eq!(
            parse_non_negative("-0.1"),
            Err("-0.1 must be >= 0".to_string())
        );
    }

    #[test]
    fn counts_are_whole_numbers_from_one() {
        assert_eq!(parse_horizon("20"), Ok(20));
        assert_eq!(
            parse_horizon("0"),
            Err("the horizon must be >= 1".to_string())
        );
        assert_eq!(
            parse_horizon("2.5"),
            Err("`2.5` is not a whole number".to_string())
        );
        assert_eq!(
            parse_horizon("-1"),
            Err("`-1` is not a whole number".to_string())
        );
        assert_eq!(parse_count("4"), Ok(4));
        assert_eq!(parse_substeps("1000"), Ok(1000));
        assert_eq!(
            parse_substeps("1001"),
            Err("1001 is more than 1000 RK4 steps per period; use at most 1000 (the default 4 suits Ts = 5 ms)".to_string())
        );
        assert_eq!(
            parse_positive("-1e300"),
            Err("-1e300 must be > 0".to_string())
        );
        assert_eq!(parse_count("0"), Err("must be >= 1".to_string()));
        assert_eq!(
            parse_count("99999999999999999999999"),
            Err("`99999999999999999999999` is too large".to_string())
        );
        assert_eq!(
            parse_count("four"),
            Err("`four` is not a whole number".to_string())
        );
    }
}
