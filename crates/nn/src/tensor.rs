//! Moving numbers between host vectors and tensors.

use burn::Tensor;
use burn::tensor::{Device, TensorData};

/// A `[rows, cols]` tensor from row-major host data.
pub fn matrix(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    assert_eq!(
        data.len(),
        rows * cols,
        "matrix: {} values for {rows}x{cols}",
        data.len()
    );
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// A rank-1 tensor from host data.
pub fn vector(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

/// Host copy of any tensor's values, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("float tensor")
}

/// The single value of a one-element tensor.
pub fn scalar<const D: usize>(t: Tensor<D>) -> f32 {
    let v = to_vec(t);
    assert_eq!(v.len(), 1, "scalar: tensor has {} values", v.len());
    v[0]
}
