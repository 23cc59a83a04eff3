//! `trmrl._native`: the Rust side of the Python package (issue 14).
//!
//! A thin layer over `trmrl-lqr`, `trmrl-envs` and `trmrl-walker`: it converts NumPy arrays
//! to and from the crates' types, releases the GIL while Rust computes, and maps the crates'
//! errors to Python exceptions with the same one-line messages as the command line. The
//! Python modules `trmrl.lqr` and `trmrl.envs` put the user-facing API (argument checks,
//! Gymnasium classes) on top; everything numeric happens in the crates.
//!
//! Two pieces of glue live here because the vector environment needs them on the Rust
//! side of the call: the seed of each episode ([`episode_seed`], shared with the single
//! environment so that both give the same episodes) and Gymnasium's next-step autoreset.

use faer::Mat;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::{PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use trmrl_envs::{Env as RustEnv, EnvError, EnvSpec, Split, Task as RustTask, TaskFamily, TaskSet};
use trmrl_lqr::{Lqr, LqrError};

create_exception!(
    trmrl.lqr,
    NotStabilizableError,
    PyValueError,
    "(sqrt(gamma) A, sqrt(gamma) B) is not stabilizable: no controller has finite cost."
);
create_exception!(
    trmrl.lqr,
    UnstableError,
    PyValueError,
    "The discounted system (or the closed loop of a warm-start gain) is unstable."
);
create_exception!(
    trmrl.lqr,
    NoConvergenceError,
    PyRuntimeError,
    "An iteration stopped before reaching its tolerance."
);

// ---------------------------------------------------------------------------------------
// LQR
// ---------------------------------------------------------------------------------------

fn lqr_err(e: LqrError) -> PyErr {
    let msg = e.to_string();
    match e {
        LqrError::NotStabilizable { .. } => NotStabilizableError::new_err(msg),
        LqrError::Unstable(_) | LqrError::WarmStartUnstable(_) => UnstableError::new_err(msg),
        LqrError::NoConvergence { .. } => NoConvergenceError::new_err(msg),
        LqrError::Decomposition(_) => PyRuntimeError::new_err(msg),
        _ => PyValueError::new_err(msg),
    }
}

fn mat(a: &PyReadonlyArray2<'_, f64>) -> Mat<f64> {
    let v = a.as_array();
    Mat::from_fn(v.nrows(), v.ncols(), |i, j| v[(i, j)])
}

fn to_numpy<'py>(py: Python<'py>, m: &Mat<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn problem(
    a: &PyReadonlyArray2<'_, f64>,
    b: &PyReadonlyArray2<'_, f64>,
    q: &PyReadonlyArray2<'_, f64>,
    r: &PyReadonlyArray2<'_, f64>,
    gamma: f64,
) -> Lqr {
    Lqr {
        a: mat(a),
        b: mat(b),
        q: mat(q),
        r: mat(r),
        gamma,
    }
}

/// `(P, K, residual)` as NumPy arrays and a float.
type DareOut<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, f64);

/// Solves the discounted DARE `P = Q + g A'PA - g^2 A'PB (R + g B'PB)^{-1} B'PA` by the
/// structure-preserving doubling algorithm and returns `(P, K, residual)`, with the
/// certainty-equivalent gain `K = -g (R + g B'PB)^{-1} B'PA` (`u = K x`) and the relative
/// residual of `P`. The GIL is released while it computes.
#[pyfunction]
#[pyo3(signature = (a, b, q, r, gamma = 1.0))]
fn solve_dare<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
    gamma: f64,
) -> PyResult<DareOut<'py>> {
    let lqr = problem(&a, &b, &q, &r, gamma);
    let sol = py.detach(|| trmrl_lqr::solve_dare(&lqr)).map_err(lqr_err)?;
    Ok((to_numpy(py, &sol.p), to_numpy(py, &sol.gain), sol.residual))
}

/// Solves the discounted DARE by Newton-Hewer iteration from a stabilizing gain `k0`
/// (`m x n`, `u = k0 x`): one to three Lyapunov solves when `k0` is near the answer. Returns
/// `(P, K, residual)`; raises `UnstableError` when `k0` does not stabilize the system.
#[pyfunction]
#[pyo3(signature = (a, b, q, r, k0, gamma = 1.0))]
#[allow(clippy::too_many_arguments)]
fn solve_dare_warm<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
    k0: PyReadonlyArray2<'py, f64>,
    gamma: f64,
) -> PyResult<DareOut<'py>> {
    let lqr = problem(&a, &b, &q, &r, gamma);
    let k0 = mat(&k0);
    let sol = py
        .detach(|| trmrl_lqr::solve_dare_warm(&lqr, k0.as_ref()))
        .map_err(lqr_err)?;
    Ok((to_numpy(py, &sol.p), to_numpy(py, &sol.gain), sol.residual))
}

/// Solves the discounted Lyapunov (Stein) equation `P = W + g A'PA` by squared Smith
/// iteration and returns `(P, residual)`; raises `UnstableError` when `sqrt(g) rho(A) >= 1`.
#[pyfunction]
#[pyo3(signature = (a, w, gamma = 1.0))]
fn solve_lyapunov<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    w: PyReadonlyArray2<'py, f64>,
    gamma: f64,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64)> {
    let (a, w) = (mat(&a), mat(&w));
    let sol = py
        .detach(|| trmrl_lqr::solve_discounted_lyapunov(a.as_ref(), w.as_ref(), gamma))
        .map_err(lqr_err)?;
    Ok((to_numpy(py, &sol.p), sol.residual))
}

/// Whether `(sqrt(g) A, sqrt(g) B)` is stabilizable: every mode with `|lambda| >= 1` passes
/// the PBH rank test.
#[pyfunction]
#[pyo3(signature = (a, b, gamma = 1.0))]
fn is_stabilizable(
    py: Python<'_>,
    a: PyReadonlyArray2<'_, f64>,
    b: PyReadonlyArray2<'_, f64>,
    gamma: f64,
) -> PyResult<bool> {
    if !(gamma > 0.0 && gamma <= 1.0) {
        return Err(lqr_err(LqrError::BadDiscount(gamma)));
    }
    let s = gamma.sqrt();
    let (a, b) = (mat(&a), mat(&b));
    if a.nrows() != a.ncols() || b.nrows() != a.nrows() {
        return Err(lqr_err(LqrError::Shape(format!(
            "A is {}x{} and B is {}x{}; A must be n x n and B n x m",
            a.nrows(),
            a.ncols(),
            b.nrows(),
            b.ncols()
        ))));
    }
    let (fa, fb) = (&a * faer::Scale(s), &b * faer::Scale(s));
    py.detach(|| trmrl_lqr::linalg::is_stabilizable(fa.as_ref(), fb.as_ref()))
        .map_err(lqr_err)
}

/// The spectral radius `max |lambda_i(A)|` of a square matrix.
#[pyfunction]
fn spectral_radius(py: Python<'_>, a: PyReadonlyArray2<'_, f64>) -> PyResult<f64> {
    let a = mat(&a);
    if a.nrows() != a.ncols() {
        return Err(lqr_err(LqrError::Shape(format!(
            "A is {}x{}; the spectral radius needs a square matrix",
            a.nrows(),
            a.ncols()
        ))));
    }
    py.detach(|| trmrl_lqr::linalg::spectral_radius(a.as_ref()))
        .map_err(lqr_err)
}

// ---------------------------------------------------------------------------------------
// Task families
// ---------------------------------------------------------------------------------------

fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::Simulator(_) | EnvError::Io(_) => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn split_name(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Test => "test",
    }
}

/// One task of a family: a point of its parameter space.
#[pyclass(frozen, from_py_object, module = "trmrl._native")]
#[derive(Clone)]
struct Task {
    inner: RustTask,
    names: Arc<Vec<String>>,
    family: String,
}

impl Task {
    /// The one-line error for a task of another family than `family` (of this `what`).
    fn check_family(&self, family: &str, what: &str) -> PyResult<()> {
        if self.family != family {
            return Err(PyValueError::new_err(format!(
                "the task is of family '{}', this {what} is '{family}'",
                self.family
            )));
        }
        Ok(())
    }
}

#[pymethods]
impl Task {
    /// `"train"` or `"test"`.
    #[getter]
    fn split(&self) -> &'static str {
        split_name(self.inner.split)
    }
    /// Position in its split.
    #[getter]
    fn index(&self) -> usize {
        self.inner.index
    }
    /// The family's name.
    #[getter]
    fn family(&self) -> &str {
        &self.family
    }
    /// The parameters as a dict `{name: value}`, in the family's order.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (n, v) in self.names.iter().zip(&self.inner.params) {
            d.set_item(n, v)?;
        }
        Ok(d)
    }
    /// The parameters as a float64 vector, in the family's order.
    #[getter]
    fn vector<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.inner.params)
    }
    fn __repr__(&self) -> String {
        format!(
            "Task({}, {}, {} parameters)",
            self.family,
            self.inner.label(),
            self.inner.params.len()
        )
    }
    fn __eq__(&self, other: &Task) -> bool {
        self.family == other.family && self.inner == other.inner
    }
}

/// A task family with its seeded training and test tasks.
#[pyclass(frozen, module = "trmrl._native")]
struct Family {
    inner: Arc<dyn TaskFamily>,
    tasks: TaskSet,
    names: Arc<Vec<String>>,
    seed: u64,
}

impl Family {
    fn wrap(&self, t: &RustTask) -> Task {
        Task {
            inner: t.clone(),
            names: self.names.clone(),
            family: self.inner.name().to_string(),
        }
    }
    fn check(&self, task: &Task) -> PyResult<()> {
        task.check_family(self.inner.name(), "family")
    }
}

fn build_family(
    name: &str,
    n_train: Option<usize>,
    n_test: Option<usize>,
    vary: Option<Vec<String>>,
) -> PyResult<(Arc<dyn TaskFamily>, usize, usize)> {
    let bad = |m: String| PyValueError::new_err(m);
    match name {
        "walker" => {
            let mut cfg = trmrl_walker::WalkerConfig::default();
            if let Some(kinds) = &vary {
                let kinds: Vec<&str> = kinds.iter().map(String::as_str).collect();
                cfg = cfg.only(&kinds).map_err(env_err)?;
            }
            if let Some(n) = n_train {
                cfg.n_train = n;
            }
            if let Some(n) = n_test {
                cfg.n_test = n;
            }
            cfg.validate().map_err(env_err)?;
            trmrl_walker::check_mujoco().map_err(env_err)?;
            let (tr, te) = (cfg.n_train, cfg.n_test);
            let fam = trmrl_walker::WalkerFamily::new(cfg).map_err(env_err)?;
            Ok((Arc::new(fam), tr, te))
        }
        "point" | "pendulum" => {
            if vary.is_some() {
                return Err(bad(format!(
                    "vary= is a walker option; the {name} family has no variation kinds"
                )));
            }
            let fam: Arc<dyn TaskFamily> =
                Arc::from(trmrl_envs::pure_family(name).map_err(env_err)?);
            let (dtr, dte) = fam.task_counts();
            let (tr, te) = (n_train.unwrap_or(dtr), n_test.unwrap_or(dte));
            if tr == 0 {
                return Err(bad(format!(
                    "n_train must be at least 1 for the {name} family"
                )));
            }
            Ok((fam, tr, te))
        }
        other => Err(env_err(EnvError::UnknownFamily(
            other.to_string(),
            trmrl_walker::FAMILIES.join(", "),
        ))),
    }
}

fn spec_dict<'py>(py: Python<'py>, s: &EnvSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &s.name)?;
    d.set_item("obs_dim", s.obs_dim)?;
    d.set_item("act_dim", s.act_dim)?;
    d.set_item("act_low", PyArray1::from_slice(py, &s.act_low))?;
    d.set_item("act_high", PyArray1::from_slice(py, &s.act_high))?;
    d.set_item("episode_len", s.episode_len)?;
    d.set_item("control_dt", s.control_dt)?;
    Ok(d)
}

#[pymethods]
impl Family {
    /// `Family(name, seed=0, n_train=None, n_test=None, vary=None)`: the family `name`
    /// (`"walker"`, `"pendulum"` or `"point"`) with `n_train` training and `n_test` test
    /// tasks drawn from `seed` (the command line's `meta.task_seed`); `vary` keeps only the
    /// walker's variation kinds named (`density`, `friction`, `damping`, `foot`, `slope`,
    /// `speed`: a target speed per task, off unless named).
    #[new]
    #[pyo3(signature = (name, seed = 0, n_train = None, n_test = None, vary = None))]
    fn new(
        name: &str,
        seed: u64,
        n_train: Option<usize>,
        n_test: Option<usize>,
        vary: Option<Vec<String>>,
    ) -> PyResult<Self> {
        let (inner, tr, te) = build_family(name, n_train, n_test, vary)?;
        let tasks = inner.sample_tasks(tr, te, seed);
        let names = Arc::new(inner.params().into_iter().map(|p| p.name).collect());
        Ok(Self {
            inner,
            tasks,
            names,
            seed,
        })
    }
    /// The family's name.
    #[getter]
    fn name(&self) -> &str {
        self.inner.name()
    }
    /// The seed the tasks were drawn from.
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }
    /// Dimensions, action bounds, episode length and control period, as a dict.
    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.inner.spec())
    }
    /// The parameters: a list of `(name, distribution, (low, high))`.
    #[getter]
    fn param_info(&self) -> Vec<(String, String, (f64, f64))> {
        self.inner
            .params()
            .into_iter()
            .map(|p| (p.name, p.distribution, p.range))
            .collect()
    }
    /// The meta-training tasks.
    #[getter]
    fn train_tasks(&self) -> Vec<Task> {
        self.tasks.train.iter().map(|t| self.wrap(t)).collect()
    }
    /// The held-out test tasks.
    #[getter]
    fn test_tasks(&self) -> Vec<Task> {
        self.tasks.test.iter().map(|t| self.wrap(t)).collect()
    }
    /// Task `index` of `split` (`"train"` or `"test"`).
    #[pyo3(signature = (index, split = "train"))]
    fn task(&self, index: usize, split: &str) -> PyResult<Task> {
        let list = match split {
            "train" => &self.tasks.train,
            "test" => &self.tasks.test,
            other => {
                return Err(PyValueError::new_err(format!(
                    "split must be 'train' or 'test', got '{other}'"
                )));
            }
        };
        list.get(index).map(|t| self.wrap(t)).ok_or_else(|| {
            PyIndexError::new_err(format!(
                "task index {index} is out of range: the {split} split has {} tasks",
                list.len()
            ))
        })
    }
    /// A task with the given parameter vector (in the family's order), to simulate a
    /// system of your own; it is checked by the family when an environment is made.
    #[pyo3(signature = (params, index = 0, split = "test"))]
    fn custom_task(&self, params: Vec<f64>, index: usize, split: &str) -> PyResult<Task> {
        let split = match split {
            "train" => Split::Train,
            "test" => Split::Test,
            other => {
                return Err(PyValueError::new_err(format!(
                    "split must be 'train' or 'test', got '{other}'"
                )));
            }
        };
        let t = RustTask {
            split,
            index,
            params,
        };
        // Building an environment validates the vector (length, ranges).
        self.inner.make_env(&t).map_err(env_err)?;
        Ok(self.wrap(&t))
    }
    /// The walker's MJCF (MuJoCo XML) for `task`, to load it into other tools.
    fn mjcf(&self, task: &Task) -> PyResult<String> {
        self.check(task)?;
        if self.inner.name() != "walker" {
            return Err(PyValueError::new_err(format!(
                "only the walker family has an MJCF model; this family is '{}'",
                self.inner.name()
            )));
        }
        let p = trmrl_walker::WalkerParams::from_task(&task.inner).map_err(env_err)?;
        Ok(trmrl_walker::mjcf::walker_xml(&p))
    }
    fn __repr__(&self) -> String {
        format!(
            "Family({}, seed={}, {} train / {} test tasks)",
            self.inner.name(),
            self.seed,
            self.tasks.train.len(),
            self.tasks.test.len()
        )
    }
}

// ---------------------------------------------------------------------------------------
// Environments
// ---------------------------------------------------------------------------------------

/// The reset seed of episode `k` of an environment whose episodes were seeded with `base`
/// (SplitMix64 of both): the single and the vector environment use the same rule, so that
/// the vector environment equals a list of single ones, autoresets included.
#[pyfunction]
fn episode_seed(base: u64, k: u64) -> u64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    mix(base ^ mix(k))
}

fn render<'py>(
    py: Python<'py>,
    env: &dyn RustEnv,
    size: u32,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let frame = env.frame();
    let buf = py
        .detach(|| trmrl_envs::render_rgb(&frame, size))
        .map_err(env_err)?;
    let arr = numpy::ndarray::Array3::from_shape_vec((size as usize, size as usize, 3), buf)
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

fn check_action(spec: &EnvSpec, a: &[f32], what: &str) -> PyResult<()> {
    if a.len() != spec.act_dim {
        return Err(PyValueError::new_err(format!(
            "{what} has {} entries; the {} family's actions have {}",
            a.len(),
            spec.name,
            spec.act_dim
        )));
    }
    Ok(())
}

/// One environment simulating one task at a time (the Gymnasium class `trmrl.envs.TrmrlEnv`
/// wraps it).
#[pyclass(module = "trmrl._native")]
struct Env {
    env: Mutex<Box<dyn RustEnv>>,
    spec: EnvSpec,
    family: Arc<dyn TaskFamily>,
    names: Arc<Vec<String>>,
}

#[pymethods]
impl Env {
    #[new]
    fn new(family: &Family, task: &Task) -> PyResult<Self> {
        family.check(task)?;
        let env = family.inner.make_env(&task.inner).map_err(env_err)?;
        Ok(Self {
            spec: env.spec().clone(),
            env: Mutex::new(env),
            family: family.inner.clone(),
            names: family.names.clone(),
        })
    }
    /// Dimensions, bounds, episode length and control period.
    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.spec)
    }
    /// Starts an episode from the initial state drawn with `seed`; returns the observation.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> Bound<'py, PyArray1<f32>> {
        let mut obs = vec![0f32; self.spec.obs_dim];
        py.detach(|| self.env.lock().unwrap().reset(seed, &mut obs));
        PyArray1::from_vec(py, obs)
    }
    /// One control step: `(obs, reward, terminated, truncated)`. Actions are clipped to the
    /// bounds; truncation comes at `episode_len` steps (none of the families terminates).
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool)> {
        let action = action.as_array().to_vec();
        check_action(&self.spec, &action, "the action")?;
        let mut obs = vec![0f32; self.spec.obs_dim];
        let out = py.detach(|| self.env.lock().unwrap().step(&action, &mut obs));
        Ok((
            PyArray1::from_vec(py, obs),
            out.reward as f64,
            out.terminated,
            out.truncated,
        ))
    }
    /// Switches to `task` (of the same family); it takes effect at the next `reset`.
    fn set_task(&self, task: &Task) -> PyResult<()> {
        task.check_family(self.family.name(), "environment")?;
        self.env
            .lock()
            .unwrap()
            .set_task(&task.inner)
            .map_err(env_err)
    }
    /// The task being simulated.
    #[getter]
    fn task(&self) -> Task {
        Task {
            inner: self.env.lock().unwrap().task().clone(),
            names: self.names.clone(),
            family: self.family.name().to_string(),
        }
    }
    /// Control steps since the last reset.
    #[getter]
    fn elapsed(&self) -> usize {
        self.env.lock().unwrap().elapsed()
    }
    /// The environment's measures of its current state, `{name: value}`: the walker's
    /// `speed` along the floor (m/s, uphill positive), which a task's `target_speed` asks
    /// for; empty for the point robot and the pendulum.
    #[getter]
    fn measures<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let env = self.env.lock().unwrap();
        let names = env.measure_names();
        let mut values = vec![0.0; names.len()];
        env.measure(&mut values);
        let out = PyDict::new(py);
        for (n, v) in names.iter().zip(values) {
            out.set_item(*n, v)?;
        }
        Ok(out)
    }
    /// A `[size, size, 3]` uint8 picture of the current state.
    #[pyo3(signature = (size = 256))]
    fn render<'py>(&self, py: Python<'py>, size: u32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let env = self.env.lock().unwrap();
        render(py, env.as_ref(), size)
    }
}

/// One sub-environment of a [`VecEnv`] with its episode bookkeeping.
struct Slot {
    env: Box<dyn RustEnv>,
    /// Seed base of its episodes (see [`episode_seed`]).
    base: u64,
    /// Episodes started since the last `reset`, minus one.
    episode: u64,
    /// Its episode ended at the last step: the next step resets it (next-step autoreset).
    needs_reset: bool,
}

struct VecState {
    slots: Vec<Slot>,
    /// `None` for one thread: the calling thread steps the environments, because handing
    /// each call to a one-thread pool costs a thread wake-up, as long as a walker step.
    pool: Option<rayon::ThreadPool>,
}

/// Runs `f` on every item, in parallel on `pool` or in order on the calling thread. Each
/// item touches only its own environment and output rows, so the result is the same.
fn for_each_item<T: Send>(
    pool: Option<&rayon::ThreadPool>,
    items: Vec<T>,
    f: impl Fn(T) + Sync + Send,
) {
    match pool {
        None => items.into_iter().for_each(f),
        Some(p) => p.install(|| items.into_par_iter().for_each(f)),
    }
}

/// `N` environments stepped together in Rust threads, with Gymnasium's next-step autoreset
/// (the class `trmrl.envs.TrmrlVectorEnv` wraps it).
#[pyclass(module = "trmrl._native")]
struct VecEnv {
    state: Mutex<VecState>,
    spec: EnvSpec,
    family: Arc<dyn TaskFamily>,
    names: Arc<Vec<String>>,
    threads: usize,
}

#[pymethods]
impl VecEnv {
    /// One environment per task in `tasks`, stepped on `threads` threads (the numbers do
    /// not depend on it).
    #[new]
    #[pyo3(signature = (family, tasks, threads = 1))]
    fn new(family: &Family, tasks: Vec<Task>, threads: usize) -> PyResult<Self> {
        if tasks.is_empty() {
            return Err(PyValueError::new_err(
                "a vector environment needs at least one task",
            ));
        }
        if threads == 0 {
            return Err(PyValueError::new_err("threads must be at least 1"));
        }
        for t in &tasks {
            family.check(t)?;
        }
        let inner: Vec<RustTask> = tasks.iter().map(|t| t.inner.clone()).collect();
        let envs = family.inner.make_envs(&inner).map_err(env_err)?;
        let pool = if threads == 1 {
            None
        } else {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(format!("thread pool: {e}")))?,
            )
        };
        let spec = envs[0].spec().clone();
        let slots = envs
            .into_iter()
            .map(|env| Slot {
                env,
                base: 0,
                episode: 0,
                needs_reset: false,
            })
            .collect();
        Ok(Self {
            spec,
            state: Mutex::new(VecState { slots, pool }),
            family: family.inner.clone(),
            names: family.names.clone(),
            threads,
        })
    }
    /// Number of environments.
    fn __len__(&self) -> usize {
        self.state.lock().unwrap().slots.len()
    }
    /// Threads that step the environments.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }
    /// Dimensions, bounds, episode length and control period.
    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.spec)
    }
    /// Resets every environment: environment `i` starts its episodes from `seeds[i]` (its
    /// first episode's seed is `episode_seed(seeds[i], 0)`); returns `[N, obs_dim]`.
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let od = self.spec.obs_dim;
        let mut guard = self.state.lock().unwrap();
        let st: &mut VecState = &mut guard;
        let n = st.slots.len();
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "{} seeds given for {n} environments",
                seeds.len()
            )));
        }
        let mut obs = vec![0f32; n * od];
        py.detach(|| {
            let items: Vec<_> = st
                .slots
                .iter_mut()
                .zip(obs.chunks_mut(od))
                .zip(&seeds)
                .collect();
            for_each_item(st.pool.as_ref(), items, |((slot, o), &seed)| {
                slot.base = seed;
                slot.episode = 0;
                slot.needs_reset = false;
                slot.env.reset(episode_seed(seed, 0), o);
            });
        });
        Ok(Array2::from_shape_vec((n, od), obs)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?
            .into_pyarray(py))
    }
    /// Steps every environment with `actions` (`[N, act_dim]` float32) and returns
    /// `(obs [N, obs_dim], rewards [N], terminated [N], truncated [N])`. An environment
    /// whose episode ended at the previous call is reset instead of stepped (Gymnasium's
    /// next-step autoreset): its row is the new first observation, reward 0, both flags off.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        let mut guard = self.state.lock().unwrap();
        let st: &mut VecState = &mut guard;
        let n = st.slots.len();
        let view = actions.as_array();
        if view.shape() != [n, ad] {
            return Err(PyValueError::new_err(format!(
                "actions have shape {:?}; this vector environment needs ({n}, {ad})",
                view.shape()
            )));
        }
        let actions: Vec<f32> = match actions.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => view.iter().copied().collect(),
        };
        let mut obs = vec![0f32; n * od];
        let mut rew = vec![0f64; n];
        let mut term = vec![false; n];
        let mut trunc = vec![false; n];
        py.detach(|| {
            let items: Vec<_> = st
                .slots
                .iter_mut()
                .zip(obs.chunks_mut(od))
                .zip(actions.chunks(ad))
                .zip(rew.iter_mut())
                .zip(term.iter_mut().zip(trunc.iter_mut()))
                .collect();
            for_each_item(
                st.pool.as_ref(),
                items,
                |((((slot, o), a), r), (te, tr))| {
                    if slot.needs_reset {
                        slot.episode += 1;
                        slot.env.reset(episode_seed(slot.base, slot.episode), o);
                        slot.needs_reset = false;
                    } else {
                        let out = slot.env.step(a, o);
                        *r = out.reward as f64;
                        *te = out.terminated;
                        *tr = out.truncated;
                        slot.needs_reset = out.terminated || out.truncated;
                    }
                },
            );
        });
        Ok((
            Array2::from_shape_vec((n, od), obs)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?
                .into_pyarray(py),
            PyArray1::from_vec(py, rew),
            PyArray1::from_vec(py, term),
            PyArray1::from_vec(py, trunc),
        ))
    }
    /// Runs `episodes` whole episodes in every environment with uniformly random actions,
    /// drawn and applied in Rust (no Python per step): the random-policy baseline of a
    /// task set, and the Rust-only rollout rate that the Python benchmark compares with.
    /// Environment `i`'s episode `k` starts from `episode_seed(seed + i, k)` and its
    /// actions come from a generator seeded `seed + i`. Returns each environment's mean
    /// return; the next `step` autoresets every environment.
    #[pyo3(signature = (episodes, seed = 0))]
    fn random_rollout<'py>(
        &self,
        py: Python<'py>,
        episodes: u64,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let spec = &self.spec;
        let mut guard = self.state.lock().unwrap();
        let st: &mut VecState = &mut guard;
        let mut means = vec![0f64; st.slots.len()];
        py.detach(|| {
            let items: Vec<_> = st
                .slots
                .iter_mut()
                .zip(means.iter_mut())
                .enumerate()
                .collect();
            for_each_item(st.pool.as_ref(), items, |(i, (slot, m))| {
                let s = seed.wrapping_add(i as u64);
                let mut policy = trmrl_envs::RandomPolicy::new(spec, s);
                let (mut obs, mut act) = (vec![0f32; spec.obs_dim], vec![0f32; spec.act_dim]);
                let mut total = 0.0;
                for k in 0..episodes {
                    slot.env.reset(episode_seed(s, k), &mut obs);
                    for _ in 0..spec.episode_len {
                        policy.act(&obs, &mut act);
                        total += slot.env.step(&act, &mut obs).reward as f64;
                    }
                }
                *m = total / episodes.max(1) as f64;
                slot.needs_reset = true;
            });
        });
        Ok(PyArray1::from_vec(py, means))
    }
    /// Switches environment `indices[j]` to `tasks[j]`; each takes effect at that
    /// environment's next reset (its autoreset, or `reset`).
    fn set_tasks(&self, indices: Vec<usize>, tasks: Vec<Task>) -> PyResult<()> {
        if indices.len() != tasks.len() {
            return Err(PyValueError::new_err(format!(
                "{} indices and {} tasks given; pass one task per index",
                indices.len(),
                tasks.len()
            )));
        }
        let mut st = self.state.lock().unwrap();
        let n = st.slots.len();
        for (&i, t) in indices.iter().zip(&tasks) {
            if i >= n {
                return Err(PyIndexError::new_err(format!(
                    "environment index {i} is out of range: there are {n}"
                )));
            }
            t.check_family(self.family.name(), "environment")?;
        }
        for (&i, t) in indices.iter().zip(&tasks) {
            st.slots[i].env.set_task(&t.inner).map_err(env_err)?;
        }
        Ok(())
    }
    /// The task of each environment.
    #[getter]
    fn tasks(&self) -> Vec<Task> {
        let st = self.state.lock().unwrap();
        st.slots
            .iter()
            .map(|s| Task {
                inner: s.env.task().clone(),
                names: self.names.clone(),
                family: self.family.name().to_string(),
            })
            .collect()
    }
    /// A `[size, size, 3]` uint8 picture of environment `index`.
    #[pyo3(signature = (index, size = 256))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        size: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let st = self.state.lock().unwrap();
        let slot = st.slots.get(index).ok_or_else(|| {
            PyIndexError::new_err(format!(
                "environment index {index} is out of range: there are {}",
                st.slots.len()
            ))
        })?;
        render(py, slot.env.as_ref(), size)
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_function(wrap_pyfunction!(solve_dare, m)?)?;
    m.add_function(wrap_pyfunction!(solve_dare_warm, m)?)?;
    m.add_function(wrap_pyfunction!(solve_lyapunov, m)?)?;
    m.add_function(wrap_pyfunction!(is_stabilizable, m)?)?;
    m.add_function(wrap_pyfunction!(spectral_radius, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add(
        "NotStabilizableError",
        py.get_type::<NotStabilizableError>(),
    )?;
    m.add("UnstableError", py.get_type::<UnstableError>())?;
    m.add("NoConvergenceError", py.get_type::<NoConvergenceError>())?;
    m.add_class::<Task>()?;
    m.add_class::<Family>()?;
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    Ok(())
}
