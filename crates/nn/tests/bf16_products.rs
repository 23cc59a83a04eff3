//! The `flex-bf16` device: `f32` matrix products from bf16-rounded operands (vendor/burn-flex,
//! `ops::matmul_bf16`). Its own test binary, because the switch holds for the whole process and
//! would change the numbers of every other test running beside it.

use burn::Tensor;
use burn::tensor::TensorData;
use trmrl_nn::device::{default_device, device_named};
use trmrl_nn::tensor::{matrix, to_vec};

/// `x` rounded to the nearest bfloat16, ties to even (finite `x`).
fn bf16(x: f32) -> f64 {
    let b = x.to_bits();
    f32::from_bits((b.wrapping_add(0x7FFF + ((b >> 16) & 1))) & 0xFFFF_0000) as f64
}

fn fill(n: usize, seed: &mut f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            *seed = (*seed * 3.7 + 0.13).fract();
            (*seed - 0.5) * 3.0
        })
        .collect()
}

/// Every layout the agents' forward and backward passes produce: `X W`, `dY W^T` (a transposed
/// right factor), `X^T dY` (a transposed left factor), batched products with a shared right
/// factor, ragged edges (rows not a multiple of 8, columns not of 16 or 32, odd `k`).
const SHAPES: [(usize, usize, usize, usize); 9] = [
    (1, 256, 256, 256),
    (1, 256, 32, 256),
    (1, 8, 16, 16),
    (1, 13, 7, 45),
    (1, 33, 65, 17),
    (1, 300, 129, 300),
    (1, 256, 256, 6),
    (1, 4, 64, 64),
    (3, 20, 40, 50),
];

fn product(
    a: &[f32],
    b: &[f32],
    (batch, m, k, n): (usize, usize, usize, usize),
    ta: bool,
    tb: bool,
) -> Vec<f32> {
    let d = default_device();
    let transposed = |x: &[f32], rows: usize, cols: usize| -> Vec<f32> {
        let mut t = vec![0.0; x.len()];
        for (p, chunk) in x.chunks(rows * cols).enumerate() {
            for i in 0..rows {
                for j in 0..cols {
                    t[p * rows * cols + j * rows + i] = chunk[i * cols + j];
                }
            }
        }
        t
    };
    if batch == 1 {
        let lhs = if ta {
            matrix(transposed(a, m, k), k, m, &d).transpose()
        } else {
            matrix(a.to_vec(), m, k, &d)
        };
        let rhs = if tb {
            matrix(transposed(b, k, n), n, k, &d).transpose()
        } else {
            matrix(b.to_vec(), k, n, &d)
        };
        to_vec(lhs.matmul(rhs))
    } else {
        let lhs = Tensor::<3>::from_data(TensorData::new(a.to_vec(), [batch, m, k]), &d);
        let rhs = Tensor::<3>::from_data(TensorData::new(b[..k * n].to_vec(), [1, k, n]), &d);
        to_vec(lhs.matmul(rhs))
    }
}

#[test]
fn bf16_products_round_the_operands_and_sum_in_f32() {
    if !burn_flex::bf16_products_supported() {
        let err = device_named("flex-bf16").unwrap_err();
        assert!(
            err.contains("AVX-512 BF16") && err.contains("use device 'flex'"),
            "{err}"
        );
        assert!(!burn_flex::bf16_products());
        eprintln!("no AVX-512 BF16 here: only the error was checked");
        return;
    }
    let mut seed = 0.3f32;
    for shape @ (batch, m, k, n) in SHAPES {
        for (ta, tb) in [(false, false), (true, false), (false, true)] {
            if batch > 1 && (ta || tb) {
                continue;
            }
            let a = fill(batch * m * k, &mut seed);
            let b = fill(batch * k * n, &mut seed);
            device_named("flex").unwrap();
            let exact = product(&a, &b, shape, ta, tb);
            device_named("flex-bf16").unwrap();
            assert!(burn_flex::bf16_products());
            let got = product(&a, &b, shape, ta, tb);
            device_named("flex").unwrap();
            assert_eq!(
                product(&a, &b, shape, ta, tb),
                exact,
                "{shape:?}: switched off, the products are f32's again"
            );
            let wide = n >= burn_flex::ops::matmul_bf16::MIN_N && m >= 8;
            let mut differs = false;
            for p in 0..batch {
                let bp = if batch > 1 { 0 } else { p };
                for i in 0..m {
                    for j in 0..n {
                        let (mut rounded, mut abs) = (0.0, 0.0);
                        for l in 0..k {
                            let (x, y) = (a[(p * m + i) * k + l], b[(bp * k + l) * n + j]);
                            rounded += bf16(x) * bf16(y);
                            abs += (x as f64 * y as f64).abs();
                        }
                        let g = got[(p * m + i) * n + j] as f64;
                        let e = exact[(p * m + i) * n + j] as f64;
                        differs |= g != e;
                        let sums = 6e-8 * (k + 1) as f64 * (1.0 + abs);
                        if wide {
                            assert!(
                                (g - rounded).abs() <= sums,
                                "{shape:?} ta {ta} tb {tb} ({p},{i},{j}): {g}, want {rounded}"
                            );
                            assert!((g - e).abs() <= abs / 128.0 + sums);
                        } else {
                            assert_eq!(g, e, "{shape:?}: narrow products stay in f32");
                        }
                    }
                }
            }
            assert_eq!(
                differs, wide,
                "{shape:?} ta {ta} tb {tb}: the bf16 path is taken exactly for wide products"
            );
        }
    }
    // A NaN operand still reaches the output (NaN checks in training keep working).
    device_named("flex-bf16").unwrap();
    let mut a = fill(64 * 64, &mut seed);
    a[5] = f32::NAN;
    let b = fill(64 * 64, &mut seed);
    let out = product(&a, &b, (1, 64, 64, 64), false, false);
    assert!(out[..64].iter().all(|v| v.is_nan()), "row 0 reads the NaN");
    assert!(out[64..].iter().all(|v| v.is_finite()));
    device_named("flex").unwrap();
}
