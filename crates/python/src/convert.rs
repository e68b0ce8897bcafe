//! NumPy arrays in and out, and Rust errors as `recede.Error`.
use nalgebra::{DMatrix, DVector};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

pyo3::create_exception!(
    recede,
    Error,
    pyo3::exceptions::PyValueError,
    "Every error of recede: bad input, an unknown robot, a missing package, a failed step. \
     The message says what is wrong and how to fix it."
);

/// `recede.Error` with `message`.
pub(crate) fn error(message: impl Into<String>) -> PyErr {
    Error::new_err(message.into())
}

/// `recede.Error` with the messages of `err` and its sources, each said once.
pub(crate) fn rust_error(err: &(dyn std::error::Error + 'static)) -> PyErr {
    let mut line = String::new();
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(err);
    while let Some(e) = cause {
        let text = e.to_string();
        if !text.is_empty() && !line.contains(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
        cause = e.source();
    }
    error(line)
}

/// `Result<T, E>` → `PyResult<T>` through [`rust_error`].
pub(crate) trait OrRaise<T> {
    fn or_raise(self) -> PyResult<T>;
    /// With `context` before the error's message.
    fn or_raise_in(self, context: &str) -> PyResult<T>;
}

impl<T, E: std::error::Error + 'static> OrRaise<T> for Result<T, E> {
    fn or_raise(self) -> PyResult<T> {
        self.map_err(|e| rust_error(&e))
    }
    fn or_raise_in(self, context: &str) -> PyResult<T> {
        self.map_err(|e| {
            let inner = rust_error(&e);
            Python::attach(|py| error(format!("{context}: {}", inner.value(py))))
        })
    }
}

/// A count given as a Python int: negative values are a `recede.Error`, not an overflow.
pub(crate) fn count(what: &str, value: i64) -> PyResult<usize> {
    usize::try_from(value)
        .map_err(|_| error(format!("{what} = {value}: must be a whole number >= 0")))
}

/// Any array-like as a float64 NumPy array (the caller's array itself when it already is).
fn as_float_array<'py>(value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = value.py();
    let np = py.import("numpy")?;
    np.getattr("asarray")?
        .call1((value, np.getattr("float64")?))
        .map_err(|e| error(format!("not an array of numbers: {e}")))
}

fn check_finite(what: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(error(format!(
            "{what}[{i}] is {}: pass finite numbers",
            values[i]
        ))),
        None => Ok(()),
    }
}

/// A 1-D float64 vector of `expected` entries (when given), finite.
pub(crate) fn vector(
    what: &str,
    value: &Bound<'_, PyAny>,
    expected: Option<usize>,
) -> PyResult<DVector<f64>> {
    // The control loop's path: a float64 array is read in place.
    let out = if let Ok(array) = value.extract::<PyReadonlyArray1<'_, f64>>() {
        match array.as_slice() {
            Ok(slice) => DVector::from_row_slice(slice),
            Err(_) => DVector::from_iterator(array.len(), array.as_array().iter().copied()),
        }
    } else {
        let array = as_float_array(value)?;
        let shape: Vec<usize> = array.getattr("shape")?.extract()?;
        if shape.len() != 1 {
            return Err(error(format!("{what} must be 1-D, got shape {shape:?}")));
        }
        let array = array.extract::<PyReadonlyArray1<'_, f64>>()?;
        DVector::from_iterator(array.len(), array.as_array().iter().copied())
    };
    if let Some(n) = expected {
        if out.len() != n {
            return Err(error(format!(
                "{what} has {} entries, expected {n}",
                out.len()
            )));
        }
    }
    check_finite(what, out.as_slice())?;
    Ok(out)
}

/// Writes `value` (1-D, `into.len()` entries, finite) into `into` without allocating when it
/// is a contiguous float64 array.
pub(crate) fn vector_into(
    what: &str,
    value: &Bound<'_, PyAny>,
    into: &mut DVector<f64>,
) -> PyResult<()> {
    if let Ok(array) = value.cast::<PyArray1<f64>>() {
        // SAFETY: the GIL is held for the copy, so no Python code can write the array
        // meanwhile; a contiguous array is a valid slice (as_slice checks). This skips
        // rust-numpy's borrow registry, the larger part of a step's overhead.
        if let Ok(slice) = unsafe { array.as_slice() } {
            if slice.len() != into.len() {
                return Err(error(format!(
                    "{what} has {} entries, expected {}",
                    slice.len(),
                    into.len()
                )));
            }
            into.as_mut_slice().copy_from_slice(slice);
            return check_finite(what, into.as_slice());
        }
    }
    *into = vector(what, value, Some(into.len()))?;
    Ok(())
}

/// Rows of a 2-D array `(K, n)` as vectors, finite.
pub(crate) fn rows(what: &str, value: &Bound<'_, PyAny>) -> PyResult<Vec<DVector<f64>>> {
    let array = as_float_array(value)?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    if shape.len() != 2 {
        return Err(error(format!(
            "{what} must be 2-D of shape (samples, joints), got shape {shape:?}"
        )));
    }
    let array = array.cast_into::<numpy::PyArray2<f64>>()?;
    let view = array.readonly();
    let view = view.as_array();
    let out: Vec<DVector<f64>> = view
        .rows()
        .into_iter()
        .map(|r| DVector::from_iterator(r.len(), r.iter().copied()))
        .collect();
    for (k, row) in out.iter().enumerate() {
        if let Some(i) = row.iter().position(|x| !x.is_finite()) {
            return Err(error(format!(
                "{what}[{k}, {i}] is {}: pass finite numbers",
                row[i]
            )));
        }
    }
    Ok(out)
}

pub(crate) fn array1<'py>(py: Python<'py>, v: &DVector<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

pub(crate) fn array1_slice<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

/// A matrix as a C-ordered `(rows, cols)` array.
pub(crate) fn array2<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    let (r, c) = m.shape();
    let data: Vec<f64> = (0..r)
        .flat_map(|i| (0..c).map(move |j| m[(i, j)]))
        .collect();
    numpy::ndarray::Array2::from_shape_vec((r, c), data)
        .map(|a| PyArray2::from_owned_array(py, a))
        .unwrap_or_else(|_| PyArray2::zeros(py, (r, c), false))
}

/// Vectors as the rows of a `(K, n)` array (`n` = `width` when `K = 0`).
pub(crate) fn stack_rows<'py>(
    py: Python<'py>,
    rows: &[DVector<f64>],
    width: usize,
) -> Bound<'py, PyArray2<f64>> {
    let n = rows.first().map_or(width, |r| r.len());
    let data: Vec<f64> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    numpy::ndarray::Array2::from_shape_vec((rows.len(), n), data)
        .map(|a| PyArray2::from_owned_array(py, a))
        .unwrap_or_else(|_| PyArray2::zeros(py, (rows.len(), n), false))
}

/// Matrices of one shape as a `(K, rows, cols)` array.
pub(crate) fn stack_matrices<'py>(
    py: Python<'py>,
    mats: &[DMatrix<f64>],
    shape: (usize, usize),
) -> Bound<'py, PyArray3<f64>> {
    let (r, c) = mats.first().map_or(shape, |m| m.shape());
    let data: Vec<f64> = mats
        .iter()
        .flat_map(|m| (0..r).flat_map(move |i| (0..c).map(move |j| m[(i, j)])))
        .collect();
    numpy::ndarray::Array3::from_shape_vec((mats.len(), r, c), data)
        .map(|a| PyArray3::from_owned_array(py, a))
        .unwrap_or_else(|_| PyArray3::zeros(py, (mats.len(), r, c), false))
}

/// A serde value as Python objects, through the `json` module (floats round-trip exactly).
pub(crate) fn to_python<'py>(
    py: Python<'py>,
    value: &impl serde::Serialize,
) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value).map_err(|e| error(e.to_string()))?;
    py.import("json")?.getattr("loads")?.call1((text,))
}

/// A joint parameter from Python: a number for every joint, a sequence (or 1-D array) of one
/// per joint, or `None` for zero on every joint. Each value finite and in `[0, max]` (`unit`
/// names what it is in errors); a sequence of `nv` values.
pub(crate) fn joint_values(
    name: &str,
    value: Option<&Bound<'_, PyAny>>,
    nv: usize,
    max: f64,
    unit: &str,
) -> PyResult<recede_robot::simulate::JointValues> {
    joint_values_in(name, value, nv, 0.0, max, unit)
}

/// [`joint_values`] with each value in `[min, max]`.
pub(crate) fn joint_values_in(
    name: &str,
    value: Option<&Bound<'_, PyAny>>,
    nv: usize,
    min: f64,
    max: f64,
    unit: &str,
) -> PyResult<recede_robot::simulate::JointValues> {
    use recede_robot::simulate::JointValues;
    let values = match value {
        None => JointValues::ZERO,
        Some(v) if v.is_none() => JointValues::ZERO,
        Some(v) => match v.extract::<f64>() {
            Ok(x) => JointValues::Every(x),
            Err(_) => JointValues::Each(v.extract::<Vec<f64>>().map_err(|_| {
                error(format!(
                    "{name}: a number for every joint, or a sequence of {nv} (one per joint)"
                ))
            })?),
        },
    };
    values
        .values(nv)
        .map_err(|e| error(format!("{name}: {e}")))?;
    if let Some(x) = values
        .iter()
        .find(|x| !(x.is_finite() && (min..=max).contains(x)))
    {
        use recede_robot::display::Num;
        return Err(error(format!(
            "{name} = {}: {unit}, finite, in [{}, {}]",
            Num(x),
            Num(min),
            Num(max)
        )));
    }
    Ok(values)
}

/// [`joint_values`], or with the text `"urdf"` the value `pick` takes from each moving joint
/// of `model` (the URDF's `<dynamics>`), in the same range.
fn joint_values_or_urdf(
    name: &str,
    value: Option<&Bound<'_, PyAny>>,
    model: &recede_robot::RobotModel,
    pick: impl Fn(&recede_robot::Joint) -> f64,
    max: f64,
    unit: &str,
) -> PyResult<recede_robot::simulate::JointValues> {
    use recede_robot::simulate::JointValues;
    let Some(text) = value.and_then(|v| v.extract::<String>().ok()) else {
        return joint_values(name, value, model.dof(), max, unit);
    };
    if text != "urdf" {
        return Err(error(format!(
            "{name} = {text:?}: a number for every joint, a sequence of one per joint, or \
             \"urdf\" (the URDF's <dynamics>)"
        )));
    }
    let values = JointValues::from_joints(model.joints.iter().map(pick));
    if let Some(x) = values
        .iter()
        .find(|x| !(x.is_finite() && (0.0..=max).contains(x)))
    {
        use recede_robot::display::Num;
        return Err(error(format!(
            "{name} = \"urdf\": the URDF gives {}: {unit}, finite, in [0, {}]",
            Num(x),
            Num(max)
        )));
    }
    Ok(values)
}

/// A joint damping from Python (N·m·s/rad, up to `recede::track::MAX_DAMPING`): a number, a
/// sequence of one per joint, `None`, or `"urdf"` for each joint's `<dynamics damping>`.
pub(crate) fn damping_values(
    name: &str,
    value: Option<&Bound<'_, PyAny>>,
    model: &recede_robot::RobotModel,
) -> PyResult<recede_robot::simulate::JointValues> {
    let unit = "a joint damping in N·m·s/rad";
    joint_values_or_urdf(
        name,
        value,
        model,
        |j| j.damping,
        recede::track::MAX_DAMPING,
        unit,
    )
}

/// [`damping_values`] for Coulomb friction (N·m, up to `recede::track::MAX_TORQUE`;
/// `"urdf"`: `<dynamics friction>`).
pub(crate) fn friction_values(
    name: &str,
    value: Option<&Bound<'_, PyAny>>,
    model: &recede_robot::RobotModel,
) -> PyResult<recede_robot::simulate::JointValues> {
    let unit = "a joint friction in N·m";
    joint_values_or_urdf(
        name,
        value,
        model,
        |j| j.friction,
        recede::track::MAX_TORQUE,
        unit,
    )
}
