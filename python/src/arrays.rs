//! numpy arrays in and out: any array-like of numbers becomes a C-contiguous float64 array
//! (no copy when it is one already), checked for its shape and finite values; results are
//! new float64 arrays.
use crate::errors::value_error;
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// `obj` as a C-contiguous, aligned float64 array (a copy only when it is not one). Complex
/// values, masked arrays and non-numeric dtypes (strings, objects, dates) are refused:
/// converting would drop the imaginary part or the mask, or parse text, without a word
/// (numpy only warns, or not at all).
pub fn f64_array<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    // The fast path takes exact ndarrays only: a masked array is an ndarray subclass.
    // SAFETY: `obj` is a live object while the GIL is held.
    let exact = unsafe { numpy::npyffi::array::PyArray_CheckExact(py, obj.as_ptr()) } != 0;
    if exact {
        if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
            if a.is_c_contiguous() && is_aligned(a) {
                return Ok(a.clone());
            }
        }
    }
    let np = py.import("numpy")?;
    if np
        .getattr("ma")?
        .call_method1("isMaskedArray", (obj,))?
        .is_truthy()?
    {
        return Err(value_error(
            "masked arrays are not accepted: fill them (a.filled(value)) or drop the masked rows",
        ));
    }
    // Numbers only: numpy would parse strings ("1.5") and turn None in an object array into
    // NaN, a wrong dtype passing for data.
    let any = np.call_method1("asarray", (obj,))?;
    let dtype = any.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if kind == "c" {
        return Err(value_error(
            "complex values are not accepted: pass the real part (a.real) if that is meant",
        ));
    }
    if !matches!(kind.as_str(), "b" | "i" | "u" | "f") {
        return Err(value_error(format!(
            "arrays of dtype {dtype} are not accepted: pass numbers (float64, or any integer \
             or float dtype, converted to float64)"
        )));
    }
    let mut a = np
        .call_method1("ascontiguousarray", (any, "float64"))?
        .cast_into::<PyArrayDyn<f64>>()?;
    // ascontiguousarray keeps a contiguous float64 array that is not aligned (a buffer at
    // an odd offset, np.frombuffer(b, offset=1)); reading it as a `&[f64]` would be
    // undefined behaviour. A fresh copy is aligned.
    if !is_aligned(&a) {
        a = np
            .call_method1("array", (a,))?
            .cast_into::<PyArrayDyn<f64>>()?;
    }
    Ok(a)
}

/// numpy's flags of an array (NPY_ARRAY_WRITEABLE, NPY_ARRAY_ALIGNED, ...).
pub fn flags<T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &Bound<'_, numpy::PyArray<T, D>>,
) -> std::os::raw::c_int {
    // SAFETY: `a` is a live array object while the GIL is held.
    unsafe { (*numpy::npyffi::_PyArray_GET_ITEM_DATA(a.as_array_ptr())).flags }
}

/// Whether the array's data is aligned for its element type (a Rust slice of it may be
/// made).
pub fn is_aligned<T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &Bound<'_, numpy::PyArray<T, D>>,
) -> bool {
    flags(a) & numpy::npyffi::NPY_ARRAY_ALIGNED != 0
}

/// Rows of `n` values: a (N, n) array, or one sample as an (n,) array (`single`).
pub struct Rows {
    pub data: Vec<f64>,
    pub rows: usize,
    pub single: bool,
}

/// Whether every value is finite, or a `ValueError` naming the input and the first index.
pub fn check_finite(name: &str, v: &[f64]) -> PyResult<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(value_error(format!(
            "input '{name}' contains a non-finite value at index {i}"
        ))),
    }
}

/// `obj` as rows of `n` finite values; `ValueError` naming `name` on another shape.
pub fn rows(py: Python<'_>, obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Rows> {
    let a = f64_array(py, obj)?;
    let shape = a.shape().to_vec();
    let (rows, single) = match shape.as_slice() {
        [m] if *m == n => (1, true),
        [r, m] if *m == n => (*r, false),
        _ => {
            return Err(value_error(format!(
                "'{name}' must have shape (N, {n}) or ({n},), got {shape:?}"
            )))
        }
    };
    let data = a
        .readonly()
        .as_slice()
        .map_err(|e| value_error(e.to_string()))?
        .to_vec();
    check_finite(name, &data)?;
    Ok(Rows { data, rows, single })
}

/// The same number of rows in every input, or a `ValueError` naming them.
pub fn same_rows(inputs: &[(&str, &Rows)]) -> PyResult<()> {
    let (first, r0) = inputs[0];
    for (name, r) in &inputs[1..] {
        if r.rows != r0.rows || r.single != r0.single {
            return Err(value_error(format!(
                "'{name}' has {} rows, '{first}' has {}",
                r.rows, r0.rows
            )));
        }
    }
    Ok(())
}

/// A float64 array of `shape` holding `data` (row-major).
pub fn array<'py>(py: Python<'py>, data: Vec<f64>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let a = PyArray1::from_vec(py, data);
    if shape.len() == 1 {
        return Ok(a.into_any());
    }
    Ok(a.reshape(shape)?.into_any())
}

/// `a` made read-only (numpy's `setflags(write=False)`): for arrays that are copies of
/// state a write could not reach.
pub fn read_only(a: Bound<'_, PyAny>) -> PyResult<Bound<'_, PyAny>> {
    let kw = pyo3::types::PyDict::new(a.py());
    kw.set_item("write", false)?;
    a.call_method("setflags", (), Some(&kw))?;
    Ok(a)
}

/// Per-sample results of `cols` values each, shaped like the input: (N, cols), or (cols,) for
/// one sample given as a 1-D array.
pub fn like_rows<'py>(
    py: Python<'py>,
    data: Vec<f64>,
    like: &Rows,
    cols: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let mut shape = Vec::with_capacity(cols.len() + 1);
    if !like.single {
        shape.push(like.rows);
    }
    shape.extend_from_slice(cols);
    if shape.is_empty() {
        return Ok(pyo3::types::PyFloat::new(py, data[0]).into_any());
    }
    array(py, data, &shape)
}

/// The `ValueError` for item `i` of `name` that is not a (len, n) array.
pub fn value_error_shape(name: &str, i: usize, shape: &[usize]) -> PyErr {
    crate::errors::value_error(format!(
        "'{name}' (trajectory {i}) must be a (len, n_dof) array, got shape {shape:?}"
    ))
}
