//! Moving numbers between host vectors and tensors.

use burn::Tensor;
use burn::module::{Module, ModuleVisitor, Param};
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

/// Row indices as an integer tensor, for `Tensor::select` (gathers that gradients flow through).
pub fn indices(idx: &[usize], device: &Device) -> Tensor<1, burn::tensor::Int> {
    let v: Vec<i32> = idx
        .iter()
        .map(|&i| i32::try_from(i).expect("index fits in i32"))
        .collect();
    Tensor::from_data(TensorData::new(v, [idx.len()]), device)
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

/// Every float parameter of `module`, flattened in visiting order: for tests
/// and checks that a network did (or did not) move.
pub fn flat_params<M: Module>(module: &M) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.extend(to_vec(p.val()));
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}
