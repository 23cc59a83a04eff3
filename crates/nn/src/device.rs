//! Device selection. Burn picks the backend at run time, so the agents take a [`Device`] and never
//! name a backend type.

use burn::tensor::Device;

/// The device the agents train on: the pure-Rust `flex` CPU backend with autodiff enabled.
///
/// `flex` without burn's `rayon` feature runs every kernel on the calling thread, which is what
/// makes single-threaded runs bit-reproducible; a second core is used at the application level
/// (see `trmrl_agents::sac`).
pub fn default_device() -> Device {
    Device::flex().autodiff()
}

/// The backends a run can name (`device = "..."` in its configuration).
pub const DEVICES: [&str; 3] = ["flex", "flex-bf16", "cuda"];

/// The training device for a backend name:
///
/// - `flex` ([`default_device`]);
/// - `flex-bf16`: the same backend with every wide enough `f32` matrix product computed from
///   operands rounded to bfloat16, with `f32` sums (`vdpbf16ps`; vendor/burn-flex,
///   `ops::matmul_bf16`), on processors with AVX-512 BF16 only. It is a switch for the whole
///   process, so naming `flex` turns it off again;
/// - `cuda` (the first NVIDIA GPU, with autodiff), which exists only in a build with this
///   crate's `cuda` feature (`cargo build --features cuda`).
///
/// Any other name, `flex-bf16` without the instructions, or `cuda` in a build without it, is a
/// one-line error naming the fix.
pub fn device_named(name: &str) -> Result<Device, String> {
    match name {
        "flex" => {
            burn_flex::set_bf16_products(false).expect("switching off cannot fail");
            Ok(default_device())
        }
        "flex-bf16" => {
            burn_flex::set_bf16_products(true).map_err(|why| {
                format!("device 'flex-bf16' needs AVX-512 BF16 matrix instructions: {why}; use device 'flex'")
            })?;
            Ok(default_device())
        }
        "cuda" => cuda_device(),
        other => Err(format!(
            "unknown device '{other}'; choose one of {}",
            DEVICES.join(", ")
        )),
    }
}

#[cfg(feature = "cuda")]
fn cuda_device() -> Result<Device, String> {
    Ok(Device::cuda(0).autodiff())
}

#[cfg(not(feature = "cuda"))]
fn cuda_device() -> Result<Device, String> {
    Err(
        "device 'cuda' needs a build with CUDA support: `cargo build --features cuda` \
         (an NVIDIA driver at run time; no toolkit needed to build)"
            .into(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_by_name() {
        assert!(device_named("flex").is_ok());
        let err = device_named("tpu").unwrap_err();
        assert!(err.contains("flex, flex-bf16, cuda"), "{err}");
        #[cfg(not(feature = "cuda"))]
        assert!(
            device_named("cuda")
                .unwrap_err()
                .contains("--features cuda")
        );
    }
}
