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
