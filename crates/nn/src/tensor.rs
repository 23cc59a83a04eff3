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

/// `[rows, row.len()]`: the same row `rows` times (one latent for a batch of states).
pub fn repeat_row(row: &[f32], rows: usize, device: &Device) -> Tensor<2> {
    let data = (0..rows).flat_map(|_| row.iter().copied()).collect();
    matrix(data, rows, row.len(), device)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use burn::tensor::activation::sigmoid;

    /// The patched burn-flex (vendor/README.md) computes `exp`, `tanh` and `sigmoid` of `f32`
    /// tensors with its own vectorizable kernels. Over a dense grid each stays within a few
    /// units in the last place of the `f64` value, and the edges (overflow, underflow, NaN,
    /// saturation, views that are not contiguous) behave as the scalar functions do.
    #[test]
    fn fast_transcendentals_are_accurate() {
        let d = default_device();
        let grid = |lo: f32, hi: f32| -> Vec<f32> {
            let n = 100_000;
            (0..=n)
                .map(|i| lo + (hi - lo) * i as f32 / n as f32)
                .collect()
        };
        let worst = |xs: &[f32], got: Vec<f32>, want: fn(f64) -> f64| -> f64 {
            xs.iter()
                .zip(got)
                .map(|(&x, g)| {
                    let w = want(x as f64);
                    ((g as f64 - w) / w.abs().max(1e-30)).abs()
                })
                .fold(0.0, f64::max)
        };
        let run = |xs: &[f32], f: fn(Tensor<1>) -> Tensor<1>| to_vec(f(vector(xs.to_vec(), &d)));
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        for (name, lo, hi, f, want, tol) in [
            (
                "exp",
                -87.0,
                88.0,
                (|t| t.exp()) as fn(Tensor<1>) -> Tensor<1>,
                f64::exp as fn(f64) -> f64,
                3e-7,
            ),
            ("tanh", -12.0, 12.0, |t| t.tanh(), f64::tanh, 3e-7),
            ("tanh near 0", -1e-3, 1e-3, |t| t.tanh(), f64::tanh, 3e-7),
            ("sigmoid", -80.0, 30.0, sigmoid, sig, 5e-7),
        ] {
            let xs = grid(lo, hi);
            let e = worst(&xs, run(&xs, f), want);
            assert!(e < tol, "{name}: worst relative error {e:e}");
        }
        let edges = [
            0.0,
            100.0,
            -200.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -95.0,
        ];
        let e = run(&edges, |t| t.exp());
        assert_eq!(&e[..5], &[1.0, f32::INFINITY, 0.0, f32::INFINITY, 0.0]);
        assert!(e[5].is_nan());
        assert!(
            (e[6] as f64 - (-95.0f64).exp()).abs() < 2e-45,
            "subnormal {:e}",
            e[6]
        );
        let t = run(&[0.0, 20.0, -20.0, f32::NAN], |t| t.tanh());
        assert_eq!(&t[..3], &[0.0, 1.0, -1.0]);
        assert!(t[3].is_nan());
        let s = run(&[-200.0, 200.0, f32::NAN, -90.0], sigmoid);
        assert_eq!(&s[..2], &[0.0, 1.0]);
        assert!(s[2].is_nan());
        // Below -88.7 the result is subnormal, not 0.
        assert!((s[3] as f64 - (-90.0f64).exp()).abs() < 3e-45, "{:e}", s[3]);
        // Just above the overflow boundary, and the sign of zero.
        assert_eq!(run(&[88.73], |t| t.exp())[0], f32::INFINITY);
        assert!(run(&[-0.0], |t| t.tanh())[0].is_sign_negative());
        // A shared tensor is left as it was; both handles see their own values.
        let a = vector(vec![0.5, -1.0, 2.0], &d);
        let b = a.clone().exp();
        assert_eq!(to_vec(a), vec![0.5, -1.0, 2.0]);
        let want: Vec<f32> = [0.5f32, -1.0, 2.0].iter().map(|x| x.exp()).collect();
        for (g, w) in to_vec(b).iter().zip(&want) {
            assert!(((g - w) / w).abs() < 3e-7, "{g} vs {w}");
        }
        // A transposed view goes through the copying path and keeps its element order.
        let m = matrix(vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6], 2, 3, &d);
        let got = to_vec(m.clone().transpose().tanh());
        let want: Vec<f32> = to_vec(m.transpose()).iter().map(|x| x.tanh()).collect();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-7, "{g} vs {w}");
        }
    }

    /// The patched burn-flex (vendor/README.md) writes matrix products into buffers that are
    /// not zero-filled first, so every element must come from gemm. Each shape class of
    /// gemm's dispatch (tiny, thin, matrix-vector both ways, `k = 1`, `k = 0`, batched,
    /// transposed) is checked against a naive product in `f64`. Before each product a
    /// NaN-filled buffer of the output's size is freed, which the allocator may hand to the
    /// product (it does not promise to), so that a kernel reading its output would show NaN.
    #[test]
    fn matmul_writes_every_element_of_an_unzeroed_output() {
        let d = default_device();
        let mut next = 0.25f32;
        let mut fill = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    next = (next * 3.7 + 0.13).fract();
                    next - 0.5
                })
                .collect()
        };
        for (batch, m, k, n) in [
            (1, 1, 1, 1),
            (1, 3, 5, 4),
            (1, 16, 16, 16),
            (1, 64, 1, 64),
            (1, 64, 2, 1),
            (1, 300, 8, 1),
            (1, 1, 8, 300),
            (1, 1, 64, 64),
            (1, 130, 70, 257),
            (1, 1024, 256, 256),
            (1, 8, 0, 8),
            (3, 5, 7, 9),
            (2, 128, 64, 32),
        ] {
            for transpose in [false, true] {
                let a = fill(batch * m * k);
                let b = fill(batch * k * n);
                // The right factor either as stored or as a transposed view of `[n, k]`.
                let mut bt = vec![0.0; batch * k * n];
                for (p, bt) in bt.chunks_mut((k * n).max(1)).enumerate() {
                    for i in 0..k {
                        for j in 0..n {
                            bt[j * k + i] = b[p * k * n + i * n + j];
                        }
                    }
                }
                let lhs = Tensor::<3>::from_data(TensorData::new(a.clone(), [batch, m, k]), &d);
                let rhs = if transpose {
                    Tensor::<3>::from_data(TensorData::new(bt.clone(), [batch, n, k]), &d)
                        .swap_dims(1, 2)
                } else {
                    Tensor::<3>::from_data(TensorData::new(b.clone(), [batch, k, n]), &d)
                };
                drop(vector(vec![f32::NAN; batch * m * n], &d).exp());
                let got = if batch == 1 {
                    // Two-dimensional operands take the strided single-product path.
                    let rhs2 = if transpose {
                        matrix(bt, n, k, &d).transpose()
                    } else {
                        matrix(b.clone(), k, n, &d)
                    };
                    to_vec(matrix(a.clone(), m, k, &d).matmul(rhs2))
                } else {
                    to_vec(lhs.matmul(rhs))
                };
                assert_eq!(got.len(), batch * m * n);
                for p in 0..batch {
                    for i in 0..m {
                        for j in 0..n {
                            let want: f64 = (0..k)
                                .map(|l| {
                                    a[p * m * k + i * k + l] as f64
                                        * b[p * k * n + l * n + j] as f64
                                })
                                .sum();
                            let g = got[p * m * n + i * n + j] as f64;
                            assert!(
                                (g - want).abs() <= 1e-5 * (1.0 + k as f64),
                                "[{batch},{m},{k},{n}] transpose {transpose}: ({p},{i},{j}) = {g}, want {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
