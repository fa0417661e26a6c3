//! numpy conversions: checked reads of caller arrays, fresh arrays for Rust to fill.

use crate::error::{VirlErr, VirlResult};
use numpy::ndarray::Dimension;
use numpy::{Element, PyArray, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArray, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Copies a float32 array of exactly `shape` into a `Vec` (row-major), or says clearly why not.
pub(crate) fn read_f32(obj: &Bound<'_, PyAny>, what: &str, shape: &[usize]) -> VirlResult<Vec<f32>> {
    let arr: PyReadonlyArrayDyn<'_, f32> = obj.extract().map_err(|_| {
        let dtype = obj.getattr("dtype").map(|d| d.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
        VirlErr::action(format!("{what} must be a float32 numpy array of shape {shape:?}; got {dtype}"))
    })?;
    if arr.shape() != shape {
        return Err(VirlErr::action(format!("{what} must have shape {shape:?}; got {:?}", arr.shape())));
    }
    Ok(arr.as_array().iter().copied().collect())
}

/// Reads an optional 1-D array of `n` elements of type `T` (a reset mask, seeds).
pub(crate) fn read_vec<T: Element + Copy>(
    obj: Option<&Bound<'_, PyAny>>,
    what: &str,
    n: usize,
) -> VirlResult<Option<Vec<T>>> {
    let Some(obj) = obj else { return Ok(None) };
    let arr: PyReadonlyArrayDyn<'_, T> = obj.extract().map_err(|_| {
        VirlErr::input(format!("{what} must be a numpy array of {} with shape ({n},)", std::any::type_name::<T>()))
    })?;
    if arr.shape() != [n] {
        return Err(VirlErr::input(format!("{what} must have shape ({n},); got {:?}", arr.shape())));
    }
    Ok(Some(arr.as_array().iter().copied().collect()))
}

/// A fresh zero-filled array, to be filled in place by Rust and handed to Python.
pub(crate) fn zeros<'py, T: Element, D: Dimension, Sh: numpy::ndarray::IntoDimension<Dim = D>>(
    py: Python<'py>,
    dims: Sh,
) -> Bound<'py, PyArray<T, D>> {
    PyArray::<T, D>::zeros(py, dims, false)
}

/// Mutable access to a fresh array's data.
pub(crate) fn writable<'py, T: Element, D: Dimension>(
    arr: &Bound<'py, PyArray<T, D>>,
) -> VirlResult<PyReadwriteArray<'py, T, D>> {
    arr.try_readwrite().map_err(|e| VirlErr::input(format!("internal: fresh array not writable: {e}")))
}

/// The contiguous data of a writable array.
pub(crate) fn slice<'a, T: Element, D: Dimension>(rw: &'a mut PyReadwriteArray<'_, T, D>) -> VirlResult<&'a mut [T]> {
    rw.as_slice_mut().map_err(|e| VirlErr::input(format!("internal: fresh array not contiguous: {e}")))
}
