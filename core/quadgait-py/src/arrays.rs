//! Array arguments that take any array-like: a float64 numpy array as it is (no copy), and a
//! list, a float32 array or a non-contiguous view converted by `numpy.ascontiguousarray`. A
//! wrong number of dimensions is a `ShapeError` naming the shape received, and something that is
//! not numeric at all a `ShapeError` too, never the bare `TypeError` ("dimensionality
//! mismatch") numpy's extraction raises: the shapes themselves are checked by each function
//! (`check_shape`), with the argument's name.

use std::ops::Deref;

use numpy::ndarray::{Dimension, Ix1, Ix2, Ix3};
use numpy::{Element, PyReadonlyArray, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::PyFailure;

/// A read-only array argument of element `T` and dimension `D`, from any array-like.
pub(crate) struct AnyArray<'py, T: Element, D: Dimension>(PyReadonlyArray<'py, T, D>);

/// A 1-D array argument.
pub(crate) type PyReadonlyArray1<'py, T> = AnyArray<'py, T, Ix1>;
/// A 2-D array argument.
pub(crate) type PyReadonlyArray2<'py, T> = AnyArray<'py, T, Ix2>;
/// A 3-D array argument.
pub(crate) type PyReadonlyArray3<'py, T> = AnyArray<'py, T, Ix3>;

impl<'py, T: Element, D: Dimension> Deref for AnyArray<'py, T, D> {
    type Target = PyReadonlyArray<'py, T, D>;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl<'a, 'py, T: Element, D: Dimension> FromPyObject<'a, 'py> for AnyArray<'py, T, D> {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        if let Ok(array) = obj.extract::<PyReadonlyArray<'py, T, D>>() {
            return Ok(Self(array));
        }
        let py = obj.py();
        let shape_error = |message: String| PyFailure::Shape(message).into_pyerr(py, "");
        let dtype = T::get_dtype(py);
        let converted = py
            .import("numpy")?
            .call_method1("ascontiguousarray", (obj, dtype.clone()))
            .map_err(|e| {
                let kind = obj
                    .get_type()
                    .name()
                    .map_or_else(|_| "?".to_owned(), |n| n.to_string());
                shape_error(format!("expected an array of {dtype}, got a {kind} ({e})"))
            })?;
        let dynamic = converted
            .extract::<PyReadonlyArrayDyn<'py, T>>()
            .map_err(|e| shape_error(format!("expected an array of {dtype}: {e}")))?;
        if let Some(ndim) = D::NDIM {
            if dynamic.ndim() != ndim {
                let shape: Vec<String> = dynamic.shape().iter().map(ToString::to_string).collect();
                return Err(shape_error(format!(
                    "expected a {ndim}-D array, got shape ({})",
                    shape.join(", ")
                )));
            }
        }
        drop(dynamic);
        Ok(Self(converted.extract::<PyReadonlyArray<'py, T, D>>()?))
    }
}
