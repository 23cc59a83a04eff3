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
pub const DEVICES: [&str; 2] = ["flex", "cuda"];

/// The training device for a backend name: `flex` ([`default_device`]), or `cuda` (the first
/// NVIDIA GPU, with autodiff), which exists only in a build with this crate's `cuda` feature
/// (`cargo build --features cuda`). Any other name, or `cuda` in a build without it, is a
/// one-line error naming the fix.
pub fn device_named(name: &str) -> Result<Device, String> {
    match name {
        "flex" => Ok(default_device()),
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
        assert!(err.contains("flex, cuda"), "{err}");
        #[cfg(not(feature = "cuda"))]
        assert!(
            device_named("cuda")
                .unwrap_err()
                .contains("--features cuda")
        );
    }
}
