//! Checkpoints: named sections (networks with their parameter ids, optimizer states, replay
//! buffers, JSON state such as counters and generator positions) in one file, written atomically.
//!
//! Atomic means a reader sees the old file or the new one, never a torn one: the bytes go to
//! `PATH.tmp.<pid>`, are flushed to disk, and the temporary file is renamed over `PATH`. A run killed
//! mid-write keeps its previous checkpoint.
//!
//! Networks are stored with their parameter ids because optimizer states are keyed by id: a
//! restored network must carry the ids its restored Adam moments refer to.
//!
//! File layout (little-endian): magic `TRMRLCK1`, `u64` section count, per section `u64` name
//! length, name, `u64` data length, data; then an FNV-1a 64-bit checksum of everything before it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::Tensor;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::TensorData;
use serde::{Serialize, de::DeserializeOwned};
use thiserror::Error;

use crate::tensor::to_vec;

const MAGIC: &[u8; 8] = b"TRMRLCK1";

#[derive(Debug, Error)]
pub enum CheckpointError {
    // The io error is the `source`: error chains print it after the path.
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint is corrupt: {0}")]
    Corrupt(String),
    #[error("checkpoint has no section '{0}'")]
    Missing(String),
    #[error("checkpoint section '{name}' does not fit the network: {detail}")]
    Mismatch { name: String, detail: String },
}

/// An in-memory checkpoint: named byte sections.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    sections: BTreeMap<String, Vec<u8>>,
}

impl Checkpoint {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn put_bytes(&mut self, name: &str, bytes: Vec<u8>) {
        self.sections.insert(name.to_string(), bytes);
    }

    pub fn bytes(&self, name: &str) -> Result<&[u8], CheckpointError> {
        self.sections
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| CheckpointError::Missing(name.to_string()))
    }

    pub fn has(&self, name: &str) -> bool {
        self.sections.contains_key(name)
    }

    pub fn put_json<T: Serialize>(&mut self, name: &str, value: &T) {
        self.put_bytes(name, serde_json::to_vec(value).expect("serializable state"));
    }

    pub fn json<T: DeserializeOwned>(&self, name: &str) -> Result<T, CheckpointError> {
        serde_json::from_slice(self.bytes(name)?)
            .map_err(|e| CheckpointError::Corrupt(format!("section '{name}': {e}")))
    }

    /// Stores every float parameter of `module` (id, shape, values) in visiting order.
    pub fn put_module<M: Module>(&mut self, name: &str, module: &M) {
        let mut w = ParamWriter::default();
        module.visit(&mut w);
        self.put_bytes(name, w.out);
    }

    /// Returns `module` with its parameters (ids and values) replaced by the stored ones; the
    /// architecture must match exactly. Gradient requirements are kept from `module`.
    pub fn load_module<M: Module>(&self, name: &str, module: M) -> Result<M, CheckpointError> {
        let mut r = ParamReader {
            bytes: self.bytes(name)?,
            pos: 0,
            error: None,
            count: 0,
        };
        let module = module.map(&mut r);
        let mismatch = |detail: String| CheckpointError::Mismatch {
            name: name.to_string(),
            detail,
        };
        if let Some(e) = r.error {
            return Err(mismatch(e));
        }
        if r.pos != r.bytes.len() {
            return Err(mismatch(format!(
                "stored network has more than {} parameters",
                r.count
            )));
        }
        Ok(module)
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&(self.sections.len() as u64).to_le_bytes());
        for (name, data) in &self.sections {
            out.extend_from_slice(&(name.len() as u64).to_le_bytes());
            out.extend_from_slice(name.as_bytes());
            out.extend_from_slice(&(data.len() as u64).to_le_bytes());
            out.extend_from_slice(data);
        }
        let sum = fnv1a(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        let bad = |m: &str| CheckpointError::Corrupt(m.to_string());
        if bytes.len() < 24 || &bytes[..8] != MAGIC {
            return Err(bad("not a trmrl checkpoint"));
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        if fnv1a(body) != u64::from_le_bytes(sum.try_into().unwrap()) {
            return Err(bad("checksum mismatch (truncated or damaged file)"));
        }
        let mut pos = 8;
        let u64_next = |pos: &mut usize| -> Result<usize, CheckpointError> {
            let v = body.get(*pos..*pos + 8).ok_or_else(|| bad("truncated"))?;
            *pos += 8;
            Ok(u64::from_le_bytes(v.try_into().unwrap()) as usize)
        };
        let n = u64_next(&mut pos)?;
        let mut sections = BTreeMap::new();
        for _ in 0..n {
            let len = u64_next(&mut pos)?;
            let name = body.get(pos..pos + len).ok_or_else(|| bad("truncated"))?;
            let name = String::from_utf8(name.to_vec()).map_err(|_| bad("section name"))?;
            pos += len;
            let len = u64_next(&mut pos)?;
            let data = body
                .get(pos..pos + len)
                .ok_or_else(|| bad("truncated"))?
                .to_vec();
            pos += len;
            sections.insert(name, data);
        }
        if pos != body.len() {
            return Err(bad("trailing bytes"));
        }
        Ok(Self { sections })
    }

    /// Writes `path` atomically (temporary file, flush to disk, rename).
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        write_atomic(path, &self.to_bytes())
    }

    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}

/// Writes `bytes` to `path` so that `path` always holds either its old or its new contents.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    // The process id keeps two processes that write the same file (several `trmrl compare`
    // shares copying one compare.toml) from renaming each other's half-written file.
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp.{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        // Make the rename itself durable; failure to open a directory is not fatal on every OS.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    remove_orphans(path);
    Ok(())
}

/// Deletes `PATH.tmp.<pid>` files that processes killed mid-write left behind (a walker
/// checkpoint is about 90 MB). Only where `/proc` says the writer is gone: a live writer's file
/// is never touched.
fn remove_orphans(path: &Path) {
    if !cfg!(target_os = "linux") || !Path::new("/proc/self").exists() {
        return;
    }
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!("{}.tmp.", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let file = file.to_string_lossy();
        let Some(pid) = file.strip_prefix(&prefix) else {
            continue;
        };
        if pid.parse::<u32>().is_ok() && !Path::new("/proc").join(pid).exists() {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// `into` with the parameter values of `from`, where `into` may read `extra` more inputs: every
/// rank-2 parameter whose first dimension is `extra` larger than `from`'s gets zero rows
/// inserted at row `at`, every other parameter must have `from`'s shape. `into` keeps its own
/// parameter ids and gradient requirements.
///
/// A dense layer computes `y = x W + b` with `W` of shape `[in, out]`, so for an input
/// `x~ = [x[..at], u, x[at..]]` the widened weight `W~ = [W[..at]; 0; W[at..]]` gives
/// `x~ W~ = x W`: the widened network computes exactly what `from` does, whatever `u` is, and
/// learns from there how to use `u` (the warm-started oracle, `trmrl_agents::multitask_sac`).
pub fn widen_inputs<M: Module>(from: &M, into: M, at: usize, extra: usize) -> Result<M, String> {
    #[derive(Default)]
    struct Values(Vec<(Vec<usize>, Vec<f32>)>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val();
            self.0.push((t.dims().to_vec(), to_vec(t)));
        }
    }
    struct Widen {
        values: std::vec::IntoIter<(Vec<usize>, Vec<f32>)>,
        at: usize,
        extra: usize,
        count: usize,
        error: Option<String>,
    }
    impl ModuleMapper for Widen {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let i = self.count;
            self.count += 1;
            if self.error.is_some() {
                return param;
            }
            let Some((shape, vals)) = self.values.next() else {
                self.error = Some(format!("the source network has only {i} parameters"));
                return param;
            };
            let (id, t, mapper) = param.consume();
            let dims = t.dims();
            let widened = D == 2 && shape.len() == 2 && dims[0] == shape[0] + self.extra;
            let data = if shape == dims.as_slice() {
                vals
            } else if widened && dims[1] == shape[1] && self.at <= shape[0] {
                let cols = shape[1];
                let mut out = vals[..self.at * cols].to_vec();
                out.resize((self.at + self.extra) * cols, 0.0);
                out.extend_from_slice(&vals[self.at * cols..]);
                out
            } else {
                self.error = Some(format!(
                    "parameter {i}: source shape {shape:?} does not widen to {dims:?} by {} inputs at {}",
                    self.extra, self.at
                ));
                return Param::from_mapped_value(id, t, mapper);
            };
            let mut new = Tensor::<D>::from_data(TensorData::new(data, dims), &t.device());
            if t.is_require_grad() {
                new = new.require_grad();
            }
            Param::from_mapped_value(id, new, mapper)
        }
    }
    let mut values = Values::default();
    from.visit(&mut values);
    let n = values.0.len();
    let mut w = Widen {
        values: values.0.into_iter(),
        at,
        extra,
        count: 0,
        error: None,
    };
    let out = into.map(&mut w);
    match w.error {
        Some(e) => Err(e),
        None if w.count != n => Err(format!(
            "the source network has {n} parameters, the widened one {}",
            w.count
        )),
        None => Ok(out),
    }
}

#[derive(Default)]
struct ParamWriter {
    out: Vec<u8>,
}

impl ModuleVisitor for ParamWriter {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        self.out.extend_from_slice(&param.id.val().to_le_bytes());
        self.out.extend_from_slice(&(D as u64).to_le_bytes());
        for d in t.dims() {
            self.out.extend_from_slice(&(d as u64).to_le_bytes());
        }
        for x in to_vec(t) {
            self.out.extend_from_slice(&x.to_le_bytes());
        }
    }
}

struct ParamReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    error: Option<String>,
    count: usize,
}

impl ParamReader<'_> {
    fn u64(&mut self) -> Option<u64> {
        let v = self.bytes.get(self.pos..self.pos + 8)?;
        self.pos += 8;
        Some(u64::from_le_bytes(v.try_into().unwrap()))
    }

    fn read<const D: usize>(&mut self, dims: [usize; D]) -> Result<(u64, Vec<f32>), String> {
        let i = self.count;
        let id = self
            .u64()
            .ok_or(format!("stored network has only {i} parameters"))?;
        let rank = self.u64().ok_or("truncated")? as usize;
        if rank != D {
            return Err(format!(
                "parameter {i}: stored rank {rank}, network rank {D}"
            ));
        }
        let mut stored = [0usize; D];
        for s in stored.iter_mut() {
            *s = self.u64().ok_or("truncated")? as usize;
        }
        if stored != dims {
            return Err(format!(
                "parameter {i}: stored shape {stored:?}, network shape {dims:?}"
            ));
        }
        let n: usize = dims.iter().product();
        let raw = self
            .bytes
            .get(self.pos..self.pos + 4 * n)
            .ok_or("truncated")?;
        self.pos += 4 * n;
        let vals = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        Ok((id, vals))
    }
}

impl ModuleMapper for ParamReader<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let (id, t, mapper) = param.consume();
        let dims = t.dims();
        let result = self.read(dims);
        self.count += 1;
        match result {
            Ok((stored_id, vals)) => {
                let device = t.device();
                let mut new = Tensor::<D>::from_data(TensorData::new(vals, dims), &device);
                if t.is_require_grad() {
                    new = new.require_grad();
                }
                Param::from_mapped_value(ParamId::from(stored_id), new, mapper)
            }
            Err(e) => {
                self.error = Some(e);
                Param::from_mapped_value(id, t, mapper)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::mlp::MlpConfig;
    use crate::rng::Rng;

    #[test]
    fn module_round_trip_restores_values_and_ids() {
        let d = default_device();
        let cfg = MlpConfig::new(3, &[5], 2);
        let a = cfg.init(&mut Rng::new(1, 0), &d);
        let mut ck = Checkpoint::new();
        ck.put_module("net", &a);
        ck.put_json("step", &42u64);
        let ck = Checkpoint::from_bytes(&ck.to_bytes()).unwrap();
        let b = ck
            .load_module("net", cfg.init(&mut Rng::new(2, 0), &d))
            .unwrap();
        assert_eq!(a.hidden[0].weight.id, b.hidden[0].weight.id);
        assert_eq!(to_vec(a.last.bias.val()), to_vec(b.last.bias.val()));
        assert!(b.last.weight.val().is_require_grad());
        assert_eq!(ck.json::<u64>("step").unwrap(), 42);
        // A different architecture is refused with a clear message.
        let err = ck
            .load_module(
                "net",
                MlpConfig::new(3, &[6], 2).init(&mut Rng::new(0, 0), &d),
            )
            .unwrap_err();
        assert!(err.to_string().contains("shape"), "{err}");
        assert!(matches!(ck.bytes("nope"), Err(CheckpointError::Missing(_))));
    }

    /// A network widened by zero rows computes what the narrow one does, whatever the extra
    /// inputs are; once its new rows move, the extra inputs count. Shapes that do not widen that
    /// way are refused.
    #[test]
    fn widened_network_computes_the_narrow_one() {
        let d = default_device();
        let narrow = MlpConfig::new(3, &[5], 2).init(&mut Rng::new(1, 0), &d);
        let wide = widen_inputs(
            &narrow,
            MlpConfig::new(5, &[5], 2).init(&mut Rng::new(2, 0), &d),
            2,
            2,
        )
        .unwrap();
        let x = [0.3, -1.2, 0.7];
        let y = to_vec(narrow.forward(crate::tensor::matrix(x.to_vec(), 1, 3, &d)));
        for u in [[0.0, 0.0], [5.0, -3.0]] {
            let xw = vec![x[0], x[1], u[0], u[1], x[2]];
            let yw = to_vec(wide.forward(crate::tensor::matrix(xw, 1, 5, &d)));
            for (a, b) in y.iter().zip(&yw) {
                assert!((a - b).abs() < 1e-6, "{y:?} vs {yw:?}");
            }
        }
        assert!(wide.hidden[0].weight.val().is_require_grad());
        let rows = to_vec(wide.hidden[0].weight.val());
        assert!(rows[2 * 5..4 * 5].iter().all(|&w| w == 0.0));
        assert!(rows[4 * 5..].iter().any(|&w| w != 0.0));
        // No extra inputs: a plain copy.
        let same = widen_inputs(
            &narrow,
            MlpConfig::new(3, &[5], 2).init(&mut Rng::new(3, 0), &d),
            3,
            0,
        )
        .unwrap();
        assert_eq!(
            to_vec(same.hidden[0].weight.val()),
            to_vec(narrow.hidden[0].weight.val())
        );
        for bad in [MlpConfig::new(5, &[6], 2), MlpConfig::new(4, &[5], 2)] {
            let err = widen_inputs(&narrow, bad.init(&mut Rng::new(0, 0), &d), 2, 2)
                .map(|_| ())
                .unwrap_err();
            assert!(err.contains("does not widen"), "{err}");
        }
    }

    #[test]
    fn atomic_save_and_corruption_detection() {
        let dir = std::env::temp_dir().join(format!("trmrl-ck-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ck.bin");
        let mut ck = Checkpoint::new();
        ck.put_bytes("x", vec![1, 2, 3]);
        ck.save(&path).unwrap();
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["ck.bin"], "no temporary file is left behind");
        // A dead writer's leftover goes with the next write; a live one's stays.
        let orphan = dir.join("ck.bin.tmp.4294967294");
        let own = dir.join(format!("ck.bin.tmp.{}", std::process::id()));
        std::fs::write(&orphan, b"half").unwrap();
        ck.save(&path).unwrap();
        assert_eq!(orphan.exists(), !cfg!(target_os = "linux"));
        assert!(!own.exists());
        assert_eq!(Checkpoint::load(&path).unwrap(), ck);
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n / 2] ^= 0xff;
        assert!(
            Checkpoint::from_bytes(&bytes)
                .unwrap_err()
                .to_string()
                .contains("checksum")
        );
        assert!(Checkpoint::from_bytes(&bytes[..n - 3]).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
