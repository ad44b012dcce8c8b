//! `dojo_envs._core`: the dojo-envs environments as a Python extension module.
//!
//! This layer only converts: Python keyword arguments into [`Params`], numpy buffers into slices
//! and [`EnvError`]s into Python exceptions carrying the Rust message. The Gymnasium classes are
//! written in Python (`python/dojo_envs/`) on top of [`PyEnv`] and [`PyVecEnv`].
//!
//! Every numpy array these classes read or write is created here once and reused, so a step
//! allocates nothing: Python copies actions into [`PyEnv::action`] / [`PyVecEnv::actions`] and
//! the vectorised results are written into the same output arrays every step.
//!
//! Rendering draws [`Env::frame`]s with `dojo_envs::render::raster` (the cargo feature
//! `raster`, the server's rasteriser) into a new uint8 array per image, since callers keep
//! images (a video recorder keeps every one); the tiny-skia canvas is kept between calls.

use std::sync::{Mutex, MutexGuard};

use dojo_envs::render::raster::{Canvas, MAX_SIDE, MIN_SIDE, SizeError, image_size};
use dojo_envs::{
    ENVS, Env, EnvError, Frame, GoalSpec, ParamKind, ParamSpec, ParamValue, Params, ResetOptions,
    RewardType, VecEnv, check_names, entry,
};
use numpy::ndarray::Dimension;
use numpy::{Element, PyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyList, PyString, PyTuple};

/// The Python exception for an environment error, with the Rust message unchanged.
fn env_error(e: EnvError) -> PyErr {
    match e {
        // Calling order, not a bad value: Gymnasium raises its ResetNeeded (a RuntimeError) too.
        EnvError::NeedsReset { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// A poisoned lock means a step panicked half-way; the environment state is then unknown.
fn poisoned<T>(_: T) -> PyErr {
    PyRuntimeError::new_err("a previous step panicked; make a new environment")
}

/// Converts Python keyword arguments into [`Params`], checking names first so an unknown name
/// is reported by the Rust registry (with the list of parameters) before any value is looked at.
fn params_from(id: &str, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Params> {
    let entry = entry(id).map_err(env_error)?;
    let mut params = Params::new();
    let Some(kwargs) = kwargs else {
        return Ok(params);
    };
    let mut names = Vec::with_capacity(kwargs.len());
    for key in kwargs.keys() {
        names.push(key.extract::<String>().map_err(|_| {
            PyValueError::new_err(format!("{id}: parameter names must be strings, got {key}"))
        })?);
    }
    check_names(id, entry.params, names.iter().map(String::as_str)).map_err(env_error)?;
    for (name, value) in names.into_iter().zip(kwargs.values()) {
        let value = if value.is_instance_of::<PyBool>() {
            ParamValue::Bool(value.extract()?)
        } else if value.is_instance_of::<PyString>() {
            ParamValue::Text(value.extract()?)
        } else if let Ok(x) = value.extract::<f64>() {
            // Also numpy scalars and ints; range and integrality are the Rust reader's job.
            ParamValue::Number(x)
        } else {
            let allowed = entry
                .params
                .iter()
                .find(|s| s.name == name)
                .map(|s| s.kind.allowed())
                .unwrap_or_default();
            let shown = value.repr().map(|r| r.to_string()).unwrap_or_default();
            return Err(PyValueError::new_err(format!(
                "{id}: parameter {name} = {} is not a number, bool or string; allowed: {allowed}",
                dojo_envs::shorten(&shown)
            )));
        };
        params.insert(name, value);
    }
    Ok(params)
}

/// The contiguous data of an array this module created and owns.
///
/// # Safety
///
/// The caller holds the GIL (this is an abi3 module, so there is no free-threaded build) and no
/// other reference into the array's data is alive on the Rust side. Python code cannot run
/// while the GIL is held, so it cannot observe or change the data during the borrow; the only
/// way to race is C code that released the GIL while working on the array in another thread,
/// which the Python classes' documentation rules out (results are overwritten by the next call).
#[expect(
    clippy::mut_from_ref,
    reason = "numpy's `as_slice_mut` has this shape; exclusivity is the caller's contract"
)]
unsafe fn owned_slice<'a, T: Element, D: Dimension>(
    array: &'a Bound<'_, PyArray<T, D>>,
) -> PyResult<&'a mut [T]> {
    // SAFETY: forwarded from this function's contract; `as_slice_mut` itself checks contiguity.
    unsafe { array.as_slice_mut() }.map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// A size error as Python sees it: about the `render_width` keyword of the Python classes.
fn size_error(e: SizeError) -> PyErr {
    PyValueError::new_err(format!("render_width: {}", e.message))
}

/// `(width, height)` of `frame` drawn `width` pixels wide. Unlike [`image_size`], 0 is refused
/// rather than taken for the server's default: the Python classes always name a width. (A
/// `u64`, so that a huge Python int gets this message rather than an `OverflowError`.)
fn render_size(frame: &Frame, width: u64) -> PyResult<(u32, u32)> {
    match u32::try_from(width) {
        Ok(w) if w != 0 => image_size(frame, w).map_err(size_error),
        _ => Err(size_error(SizeError::width(format!(
            "{width} is outside {MIN_SIDE} to {MAX_SIDE} pixels"
        )))),
    }
}

/// The kept canvas when it is `width` x `height`, else a new one of that size in its place.
fn fitted(slot: &mut Option<Canvas>, width: u32, height: u32) -> Result<&mut Canvas, SizeError> {
    if slot
        .as_ref()
        .is_some_and(|c| (c.width(), c.height()) != (width, height))
    {
        *slot = None;
    }
    match slot {
        Some(c) => Ok(c),
        None => Ok(slot.insert(Canvas::new(width, height)?)),
    }
}

/// Draws `frames` into new uint8 arrays `[height, width, 3]` (one each), the GIL released while
/// drawing into them.
fn draw_frames<'py>(
    py: Python<'py>,
    canvas: &mut Option<Canvas>,
    frames: &[Frame],
    width: u64,
) -> PyResult<Vec<Bound<'py, PyArray3<u8>>>> {
    let mut sizes = Vec::with_capacity(frames.len());
    let mut images = Vec::with_capacity(frames.len());
    for frame in frames {
        let (w, h) = render_size(frame, width)?;
        sizes.push((w, h));
        images.push(PyArray3::<u8>::zeros(
            py,
            [h as usize, w as usize, 3],
            false,
        ));
    }
    let mut outs = Vec::with_capacity(images.len());
    for image in &images {
        // SAFETY: each array was created just above (contiguous, this module's) and no Python
        // code has seen it yet, so nothing else reads or writes its data, also while the GIL is
        // released below; each slice is the only reference into its array.
        let out = unsafe { image.as_slice_mut() };
        outs.push(out.map_err(|e| PyRuntimeError::new_err(e.to_string()))?);
    }
    py.detach(|| {
        for ((frame, out), &(w, h)) in frames.iter().zip(outs).zip(&sizes) {
            let canvas = fitted(canvas, w, h)?;
            canvas.draw(frame);
            canvas.write_rgb(out);
        }
        Ok(())
    })
    .map_err(size_error)?;
    Ok(images)
}

/// The registry as Python data: id, summary, default spec and parameter table of every env.
#[pyfunction]
fn registry(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let out = PyList::empty(py);
    for e in ENVS {
        let spec = dojo_envs::spec(e.id, &Params::new()).map_err(env_error)?;
        let d = PyDict::new(py);
        d.set_item("id", e.id)?;
        d.set_item("summary", e.summary)?;
        d.set_item("max_episode_steps", spec.max_episode_steps)?;
        d.set_item("reward_threshold", spec.reward_threshold)?;
        d.set_item("goal", spec.goal.is_some())?;
        let params = PyList::empty(py);
        for p in e.params {
            params.append(param_dict(py, p)?)?;
        }
        d.set_item("params", params)?;
        out.append(d)?;
    }
    Ok(out)
}

/// One parameter's declaration as a dict (name, doc, kind, default and range or options).
fn param_dict<'py>(py: Python<'py>, p: &ParamSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", p.name)?;
    d.set_item("doc", p.doc)?;
    d.set_item("allowed", p.kind.allowed())?;
    match p.kind {
        ParamKind::Float { default, min, max } => {
            d.set_item("kind", "float")?;
            d.set_item("default", default)?;
            d.set_item("min", min)?;
            d.set_item("max", max)?;
        }
        ParamKind::Int { default, min, max } => {
            d.set_item("kind", "int")?;
            d.set_item("default", default)?;
            d.set_item("min", min)?;
            d.set_item("max", max)?;
        }
        ParamKind::Bool { default } => {
            d.set_item("kind", "bool")?;
            d.set_item("default", default)?;
        }
        ParamKind::Choice { default, options } => {
            d.set_item("kind", "choice")?;
            d.set_item("default", default)?;
            d.set_item("options", options.to_vec())?;
        }
    }
    Ok(d)
}

/// The spec fields the Python classes build their spaces and metadata from.
fn spec_dict<'py>(py: Python<'py>, spec: &dojo_envs::EnvSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("id", &spec.id)?;
    d.set_item(
        "observation_low",
        PyArray1::from_slice(py, &spec.observation_space.low),
    )?;
    d.set_item(
        "observation_high",
        PyArray1::from_slice(py, &spec.observation_space.high),
    )?;
    // A box gives its bounds; a discrete space its number of actions (Gymnasium's Discrete).
    match &spec.action_space {
        dojo_envs::ActionSpace::Box(b) => {
            d.set_item("action_low", PyArray1::from_slice(py, &b.low))?;
            d.set_item("action_high", PyArray1::from_slice(py, &b.high))?;
            d.set_item("action_n", py.None())?;
        }
        dojo_envs::ActionSpace::Discrete(space) => {
            d.set_item("action_low", py.None())?;
            d.set_item("action_high", py.None())?;
            d.set_item("action_n", space.n)?;
        }
    }
    d.set_item("max_episode_steps", spec.max_episode_steps)?;
    d.set_item("reward_threshold", spec.reward_threshold)?;
    match &spec.goal {
        None => d.set_item("goal", py.None())?,
        Some(g) => {
            let goal = PyDict::new(py);
            goal.set_item("observation", (g.observation.start, g.observation.end))?;
            goal.set_item(
                "achieved_goal",
                (g.achieved_goal.start, g.achieved_goal.end),
            )?;
            goal.set_item("desired_goal", (g.desired_goal.start, g.desired_goal.end))?;
            goal.set_item("distance_threshold", g.distance_threshold)?;
            let reward = match g.reward_type {
                RewardType::Sparse => "sparse",
                RewardType::Dense => "dense",
            };
            goal.set_item("reward_type", reward)?;
            d.set_item("goal", goal)?;
        }
    }
    Ok(d)
}

/// Gymnasium-Robotics' `compute_reward` over rows: `achieved` and `desired` are `[m, k]`.
fn rewards_of<'py>(
    py: Python<'py>,
    goal: &GoalSpec,
    achieved: PyReadonlyArray2<'py, f32>,
    desired: PyReadonlyArray2<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (a, d) = (achieved.as_array(), desired.as_array());
    let k = goal.achieved_goal.len();
    if a.dim() != d.dim() || a.ncols() != k {
        return Err(PyValueError::new_err(format!(
            "compute_reward: achieved_goal {:?} and desired_goal {:?} must have the same shape, \
             with {k} values per goal",
            a.shape(),
            d.shape()
        )));
    }
    let mut out = Vec::with_capacity(a.nrows());
    let (mut ra, mut rd) = (vec![0.0f32; k], vec![0.0f32; k]);
    for (row_a, row_d) in a.rows().into_iter().zip(d.rows()) {
        // Rows of a strided view need not be contiguous; copy them into slices.
        ra.iter_mut().zip(row_a).for_each(|(o, v)| *o = *v);
        rd.iter_mut().zip(row_d).for_each(|(o, v)| *o = *v);
        out.push(goal.compute_reward(&ra, &rd));
    }
    Ok(PyArray1::from_vec(py, out))
}

/// One environment (`dojo_envs.make`'s core): reset, step, spaces and goal functions.
#[pyclass(module = "dojo_envs._core", name = "Env")]
struct PyEnv {
    // A Mutex only to make the class `Sync`, as pyo3 requires; `&mut self` methods reach the
    // environment through `get_mut`, which takes no lock.
    env: Mutex<Box<dyn Env>>,
    goal: Option<GoalSpec>,
    /// Python writes the next action here; read by `step`.
    action: Py<PyArray1<f32>>,
    action_copy: Vec<f32>,
    /// What `render` draws into, made at the first call.
    canvas: Option<Canvas>,
}

impl PyEnv {
    fn env(&mut self) -> PyResult<&mut Box<dyn Env>> {
        self.env.get_mut().map_err(poisoned)
    }

    fn locked(&self) -> PyResult<MutexGuard<'_, Box<dyn Env>>> {
        self.env.lock().map_err(poisoned)
    }

    fn goal(&self) -> PyResult<&GoalSpec> {
        self.goal
            .as_ref()
            .ok_or_else(|| PyValueError::new_err("not a goal environment"))
    }
}

#[pymethods]
impl PyEnv {
    /// Makes environment `id` with parameters given as keyword arguments.
    #[new]
    #[pyo3(signature = (id, **params))]
    fn new(py: Python<'_>, id: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let params = params_from(id, params)?;
        let env = dojo_envs::make(id, &params).map_err(env_error)?;
        let act_dim = env.spec().action_space.dim();
        Ok(Self {
            goal: env.spec().goal.clone(),
            env: Mutex::new(env),
            action: PyArray1::zeros(py, act_dim, false).unbind(),
            action_copy: vec![0.0; act_dim],
            canvas: None,
        })
    }

    /// The spec as a dict of bounds (numpy float32), time limit, threshold and goal layout.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.locked()?.spec())
    }

    /// The buffer `step` reads its action from (float32, the action space's shape).
    #[getter]
    fn action<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        self.action.bind(py).clone()
    }

    /// Starts an episode (reseeding with `seed` if given; `state` picks the physical start
    /// state) and returns a new float32 array with the first observation.
    #[pyo3(signature = (seed=None, state=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        state: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let options = ResetOptions { state };
        let obs = self.env()?.reset(seed, &options).map_err(env_error)?;
        Ok(PyArray1::from_slice(py, obs))
    }

    /// Steps with the action in the `action` buffer; returns (a new observation array, reward,
    /// terminated, truncated).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool)> {
        {
            let action = self.action.bind(py);
            // SAFETY: `action` was created by `new` and only this object writes it from Rust;
            // the GIL is held (see `owned_slice`).
            let src = unsafe { owned_slice(action)? };
            self.action_copy.copy_from_slice(src);
        }
        let Self {
            env, action_copy, ..
        } = self;
        let step = env
            .get_mut()
            .map_err(poisoned)?
            .step(action_copy)
            .map_err(env_error)?;
        Ok((
            PyArray1::from_slice(py, step.observation),
            step.reward,
            step.terminated,
            step.truncated,
        ))
    }

    /// Whether the current achieved goal is within the distance threshold of the desired one.
    fn is_success(&self) -> PyResult<bool> {
        let goal = self.goal()?;
        let env = self.locked()?;
        let obs = env.observation();
        Ok(goal.is_success(
            &obs[goal.achieved_goal.clone()],
            &obs[goal.desired_goal.clone()],
        ))
    }

    /// The reward of each row of `achieved` (float32 `[m, k]`) under the same row of `desired`,
    /// computed by the same Rust function as `step`'s reward.
    fn compute_reward<'py>(
        &self,
        py: Python<'py>,
        achieved: PyReadonlyArray2<'py, f32>,
        desired: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        rewards_of(py, self.goal()?, achieved, desired)
    }

    /// The complete state as bytes, for `load_state` into an identically made environment.
    fn save_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = self.locked()?.save_state().map_err(env_error)?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// Restores a state from `save_state`.
    fn load_state(&mut self, state: &[u8]) -> PyResult<()> {
        self.env()?.load_state(state).map_err(env_error)
    }

    /// Seconds of simulation one step covers (the frames' `dt`).
    fn frame_dt(&self) -> PyResult<f32> {
        Ok(self.locked()?.frame().dt)
    }

    /// `(height, width)` of the images `render(width)` makes; a `ValueError` naming
    /// `render_width` when either side would be outside 16 to 800 pixels.
    fn render_size(&self, width: u64) -> PyResult<(u32, u32)> {
        let (w, h) = render_size(&self.locked()?.frame(), width)?;
        Ok((h, w))
    }

    /// The current state drawn `width` pixels wide, as a new uint8 array `[height, width, 3]`.
    fn render<'py>(&mut self, py: Python<'py>, width: u64) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let frame = self.env()?.frame();
        let mut images = draw_frames(py, &mut self.canvas, &[frame], width)?;
        images
            .pop()
            .ok_or_else(|| PyRuntimeError::new_err("no image drawn"))
    }
}

/// N copies stepped together with same-step automatic reset, writing into fixed numpy arrays.
#[pyclass(module = "dojo_envs._core", name = "VecEnv")]
struct PyVecEnv {
    // See `PyEnv::env` for why a Mutex.
    env: Mutex<Box<dyn VecEnv>>,
    goal: Option<GoalSpec>,
    obs_dim: usize,
    action_copy: Vec<f32>,
    actions: Py<PyArray2<f32>>,
    observations: Py<PyArray2<f32>>,
    rewards: Py<PyArray1<f64>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    done: Py<PyArray1<bool>>,
    final_observations: Py<PyArray2<f32>>,
    episode_returns: Py<PyArray1<f64>>,
    episode_lengths: Py<PyArray1<i64>>,
    /// For goal environments: success of the current and of the final observations.
    is_success: Py<PyArray1<f64>>,
    final_is_success: Py<PyArray1<f64>>,
    /// What `render` draws into, made at the first call and shared by the copies.
    canvas: Option<Canvas>,
}

/// Copies observations into the `observations` array and, for goal environments, their
/// successes into `is_success`.
fn publish(
    py: Python<'_>,
    goal: Option<&GoalSpec>,
    obs: &[f32],
    obs_dim: usize,
    out: &Py<PyArray2<f32>>,
    is_success: &Py<PyArray1<f64>>,
) -> PyResult<()> {
    // SAFETY: arrays created by `PyVecEnv::new`, GIL held, no other Rust borrow (`owned_slice`).
    unsafe { owned_slice(out.bind(py))? }.copy_from_slice(obs);
    if let Some(goal) = goal {
        // SAFETY: as above.
        let succ = unsafe { owned_slice(is_success.bind(py))? };
        successes(goal, obs, obs_dim, succ);
    }
    Ok(())
}

/// Writes 1.0 or 0.0 per row of `obs` for whether its achieved goal meets its desired goal.
fn successes(goal: &GoalSpec, obs: &[f32], obs_dim: usize, out: &mut [f64]) {
    for (row, s) in obs.chunks_exact(obs_dim).zip(out) {
        let hit = goal.is_success(
            &row[goal.achieved_goal.clone()],
            &row[goal.desired_goal.clone()],
        );
        *s = f64::from(u8::from(hit));
    }
}

#[pymethods]
impl PyVecEnv {
    /// Makes `num_envs` copies of environment `id` with parameters given as keyword arguments.
    #[new]
    #[pyo3(signature = (id, num_envs, **params))]
    fn new(
        py: Python<'_>,
        id: &str,
        num_envs: usize,
        params: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let params = params_from(id, params)?;
        let env = dojo_envs::make_vec(id, &params, num_envs).map_err(env_error)?;
        let n = num_envs;
        let obs_dim = env.spec().observation_space.dim();
        let act_dim = env.spec().action_space.dim();
        Ok(Self {
            goal: env.spec().goal.clone(),
            env: Mutex::new(env),
            obs_dim,
            action_copy: vec![0.0; n * act_dim],
            actions: PyArray2::zeros(py, [n, act_dim], false).unbind(),
            observations: PyArray2::zeros(py, [n, obs_dim], false).unbind(),
            rewards: PyArray1::zeros(py, n, false).unbind(),
            terminated: PyArray1::zeros(py, n, false).unbind(),
            truncated: PyArray1::zeros(py, n, false).unbind(),
            done: PyArray1::zeros(py, n, false).unbind(),
            final_observations: PyArray2::zeros(py, [n, obs_dim], false).unbind(),
            episode_returns: PyArray1::zeros(py, n, false).unbind(),
            episode_lengths: PyArray1::zeros(py, n, false).unbind(),
            is_success: PyArray1::zeros(py, n, false).unbind(),
            final_is_success: PyArray1::zeros(py, n, false).unbind(),
            canvas: None,
        })
    }

    /// The spec every copy shares, as `Env.spec` gives it.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.env.lock().map_err(poisoned)?.spec())
    }

    /// The fixed arrays, by name: `actions` (input) and the outputs `observations`, `rewards`,
    /// `terminated`, `truncated`, `done`, `final_observations`, `episode_returns`,
    /// `episode_lengths`, `is_success`, `final_is_success`.
    fn buffers<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("actions", self.actions.bind(py))?;
        d.set_item("observations", self.observations.bind(py))?;
        d.set_item("rewards", self.rewards.bind(py))?;
        d.set_item("terminated", self.terminated.bind(py))?;
        d.set_item("truncated", self.truncated.bind(py))?;
        d.set_item("done", self.done.bind(py))?;
        d.set_item("final_observations", self.final_observations.bind(py))?;
        d.set_item("episode_returns", self.episode_returns.bind(py))?;
        d.set_item("episode_lengths", self.episode_lengths.bind(py))?;
        d.set_item("is_success", self.is_success.bind(py))?;
        d.set_item("final_is_success", self.final_is_success.bind(py))?;
        Ok(d)
    }

    /// Resets every copy (copy `i` seeded with `seed + i` when a seed is given) into the
    /// `observations` array.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, py: Python<'_>, seed: Option<u64>) -> PyResult<()> {
        let Self {
            env,
            goal,
            obs_dim,
            observations,
            is_success,
            ..
        } = self;
        let env = env.get_mut().map_err(poisoned)?;
        let obs = py.detach(|| env.reset(seed)).map_err(env_error)?;
        publish(py, goal.as_ref(), obs, *obs_dim, observations, is_success)
    }

    /// Steps every copy with the rows of the `actions` array, the GIL released while the
    /// physics runs, and writes the results into the output arrays. Returns whether any copy's
    /// episode ended (and was reset) in this step.
    fn step(&mut self, py: Python<'_>) -> PyResult<bool> {
        {
            let actions = self.actions.bind(py);
            // SAFETY: an array created by `new`, GIL held, no other Rust borrow (see `owned_slice`).
            let src = unsafe { owned_slice(actions)? };
            self.action_copy.copy_from_slice(src);
        }
        let Self {
            env,
            goal,
            obs_dim,
            action_copy,
            observations,
            rewards,
            terminated,
            truncated,
            done,
            final_observations,
            episode_returns,
            episode_lengths,
            is_success,
            final_is_success,
            ..
        } = self;
        let env = env.get_mut().map_err(poisoned)?;
        let actions: &[f32] = action_copy;
        let step = py.detach(|| env.step(actions)).map_err(env_error)?;
        // Every `owned_slice` below is on an array created by `new`, with the GIL held, one
        // at a time: the contract `owned_slice` states.
        // SAFETY: as stated above.
        unsafe { owned_slice(observations.bind(py))? }.copy_from_slice(step.observations);
        // SAFETY: as stated above.
        unsafe { owned_slice(rewards.bind(py))? }.copy_from_slice(step.rewards);
        // SAFETY: as stated above.
        unsafe { owned_slice(terminated.bind(py))? }.copy_from_slice(step.terminated);
        // SAFETY: as stated above.
        unsafe { owned_slice(truncated.bind(py))? }.copy_from_slice(step.truncated);
        let mut any_done = false;
        {
            // SAFETY: as stated above.
            let out = unsafe { owned_slice(done.bind(py))? };
            for (i, d) in out.iter_mut().enumerate() {
                *d = step.done(i);
                any_done |= *d;
            }
        }
        if any_done {
            // SAFETY: as stated above.
            unsafe { owned_slice(final_observations.bind(py))? }
                .copy_from_slice(step.final_observations);
            // SAFETY: as stated above.
            unsafe { owned_slice(episode_returns.bind(py))? }.copy_from_slice(step.episode_returns);
            // SAFETY: as stated above.
            let lengths = unsafe { owned_slice(episode_lengths.bind(py))? };
            for (o, l) in lengths.iter_mut().zip(step.episode_lengths) {
                *o = i64::from(*l);
            }
        }
        if let Some(goal) = goal {
            // SAFETY: as stated above.
            let succ = unsafe { owned_slice(is_success.bind(py))? };
            successes(goal, step.observations, *obs_dim, succ);
            if any_done {
                // SAFETY: as stated above.
                let succ = unsafe { owned_slice(final_is_success.bind(py))? };
                successes(goal, step.final_observations, *obs_dim, succ);
            }
        }
        Ok(any_done)
    }

    /// Gymnasium-Robotics' `compute_reward` over rows, as `Env.compute_reward`.
    fn compute_reward<'py>(
        &self,
        py: Python<'py>,
        achieved: PyReadonlyArray2<'py, f32>,
        desired: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let goal = self
            .goal
            .as_ref()
            .ok_or_else(|| PyValueError::new_err("not a goal environment"))?;
        rewards_of(py, goal, achieved, desired)
    }

    /// The state of every copy as bytes, for `load_state`.
    fn save_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = self
            .env
            .lock()
            .map_err(poisoned)?
            .save_state()
            .map_err(env_error)?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// Restores a state from `save_state` and republishes the observations.
    fn load_state(&mut self, py: Python<'_>, state: &[u8]) -> PyResult<()> {
        let Self {
            env,
            goal,
            obs_dim,
            observations,
            is_success,
            ..
        } = self;
        let env = env.get_mut().map_err(poisoned)?;
        env.load_state(state).map_err(env_error)?;
        let obs = env.observations();
        publish(py, goal.as_ref(), obs, *obs_dim, observations, is_success)
    }

    /// Seconds of simulation one step covers (the frames' `dt`).
    fn frame_dt(&self) -> PyResult<f32> {
        let env = self.env.lock().map_err(poisoned)?;
        Ok(env.frame(0).map_err(env_error)?.dt)
    }

    /// `(height, width)` of the images `render(width)` makes, as `Env.render_size`.
    fn render_size(&self, width: u64) -> PyResult<(u32, u32)> {
        let env = self.env.lock().map_err(poisoned)?;
        let (w, h) = render_size(&env.frame(0).map_err(env_error)?, width)?;
        Ok((h, w))
    }

    /// Every copy's current state drawn `width` pixels wide: a tuple of new uint8 arrays
    /// `[height, width, 3]`, copy `i` at index `i`, all drawn with the GIL released once.
    fn render<'py>(&mut self, py: Python<'py>, width: u64) -> PyResult<Bound<'py, PyTuple>> {
        let env = self.env.get_mut().map_err(poisoned)?;
        let frames = (0..env.num_envs())
            .map(|i| env.frame(i))
            .collect::<Result<Vec<_>, _>>()
            .map_err(env_error)?;
        let images = draw_frames(py, &mut self.canvas, &frames, width)?;
        PyTuple::new(py, images)
    }
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    m.add_function(wrap_pyfunction!(registry, m)?)?;
    Ok(())
}
