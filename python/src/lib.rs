//! `fidnet._fidnet`: the native part of the `fidnet` Python package (PyO3).
//!
//! Thin: every computation is the library's. What is here converts NumPy arrays to and from the
//! library's types (one copy in, none out), releases the GIL while fidnet works, and turns
//! [`fidnet::Error`] into the `fidnet.Error` hierarchy (defined in `fidnet/_errors.py`) with the same
//! message the CLI prints after `error: `.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyType};

use fidnet::io::batch::OutputKinds;
use fidnet::error::Error;
use fidnet::gpu::Precision;
use fidnet::model::Model;
use fidnet::pipeline::{DeviceChoice, OpenOptions, Pipeline, PrecisionChoice, TuneSource};
use fidnet::stages::postprocess::{KnnParams, PostProcess};
use fidnet::io::scan::{Scan, ScanFormat};
use fidnet::sensor::{ProjectionChoice, Sensor, SensorOverrides, PRESET_NAMES};

// ---------------------------------------------------------------------------------------------
// Errors

/// The Python class (in `fidnet._errors`) that stands for a library error.
fn error_class(e: &Error) -> &'static str {
    #[allow(unreachable_patterns)]
    match e {
        Error::Io { .. } => "FileError",
        Error::Format { .. } => "FormatError",
        Error::UnusableScan { .. } => "ScanError",
        Error::Weights { .. } => "WeightsError",
        Error::InvalidSetting(_) => "SettingError",
        Error::NoAdapter(_) | Error::MissingFeature { .. } => "GpuUnavailableError",
        Error::Gpu(_) | Error::Wgpu { .. } => "GpuError",
        Error::ShapeMismatch { .. } => "ShapeError",
        Error::Limit { .. } => "LimitError",
        Error::NonFinite { .. } => "NonFiniteError",
        Error::OutputIsInput { .. }
        | Error::OutputCollision { .. }
        | Error::OutputClash { .. } => "OutputError",
        Error::Bag { .. } => "FormatError",
        Error::Internal(_) => "InternalError",
        _ => "Error",
    }
}

/// Converts a library error into the matching `fidnet.Error` subclass; the message is the error's
/// `Display`, exactly what `fidnet` prints after `error: `.
fn py_err(py: Python<'_>, e: Error) -> PyErr {
    let msg = e.to_string();
    let cls = py
        .import("fidnet._errors")
        .and_then(|m| m.getattr(error_class(&e)))
        .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
    match cls {
        Ok(cls) => PyErr::from_type(cls, msg),
        Err(import_failed) => import_failed,
    }
}

/// `Result` of the library, converted.
trait OrPy<T> {
    fn or_py(self, py: Python<'_>) -> PyResult<T>;
}

impl<T> OrPy<T> for fidnet::Result<T> {
    fn or_py(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| py_err(py, e))
    }
}

// ---------------------------------------------------------------------------------------------
// Settings, as the CLI reads them

/// The CLI's sensor flags (`--sensor`, `--height`, … `--projection`), resolved the same way
/// (`fidnet`'s `SensorArgs::sensor`).
struct SensorOptions {
    sensor: String,
    height: Option<u32>,
    width: Option<u32>,
    fov_up: Option<f32>,
    fov_down: Option<f32>,
    remission_scale: Option<f32>,
    projection: String,
}

impl SensorOptions {
    fn build(&self) -> fidnet::Result<Sensor> {
        let mut s = Sensor::preset(&self.sensor)?.with_overrides(&SensorOverrides {
            height: self.height,
            width: self.width,
            fov_up_deg: self.fov_up,
            fov_down_deg: self.fov_down,
            remission_scale: self.remission_scale,
        });
        s.projection = match self.projection.to_ascii_lowercase().as_str() {
            "auto" => ProjectionChoice::Auto,
            "spherical" => ProjectionChoice::Spherical,
            "ring" => ProjectionChoice::Ring,
            other => {
                return Err(Error::InvalidSetting(format!(
                    "unknown projection '{other}' (known: auto, spherical, ring)"
                )))
            }
        };
        s.validate()?;
        Ok(s)
    }
}

fn parse_format(format: Option<&str>) -> fidnet::Result<Option<ScanFormat>> {
    format.map(ScanFormat::from_name).transpose()
}

fn parse_precision(p: &str) -> fidnet::Result<Precision> {
    match p.to_ascii_lowercase().as_str() {
        "f32" => Ok(Precision::F32),
        "f16" => Ok(Precision::F16),
        other => Err(Error::InvalidSetting(format!(
            "unknown precision '{other}' (known: f32, f16)"
        ))),
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Device {
    Auto,
    Gpu,
    Cpu,
}

fn parse_device(d: &str) -> fidnet::Result<Device> {
    match d.to_ascii_lowercase().as_str() {
        "auto" => Ok(Device::Auto),
        "gpu" => Ok(Device::Gpu),
        "cpu" => Ok(Device::Cpu),
        other => Err(Error::InvalidSetting(format!(
            "unknown device '{other}' (known: auto, gpu, cpu)"
        ))),
    }
}

// ---------------------------------------------------------------------------------------------
// Arrays

/// Where an array came from, in messages.
const ARRAY_SOURCE: &str = "points";

/// The shape an array-like will have, read without converting it (`None` when it has no `shape`,
/// e.g. a list: then it is converted first).
fn declared_shape(obj: &Bound<'_, PyAny>) -> Option<Vec<usize>> {
    obj.getattr("shape").ok()?.extract::<Vec<usize>>().ok()
}

/// Refuses an array of more than [`fidnet::limits::MAX_SCAN_POINTS`] rows before anything is
/// copied, with the message a scan file of that many points gets.
fn check_points_limit(py: Python<'_>, rows: usize) -> PyResult<()> {
    if rows > fidnet::limits::MAX_SCAN_POINTS {
        return Err(py_err(
            py,
            Error::Limit {
                what: format!("{ARRAY_SOURCE}: points in the scan"),
                limit: fidnet::limits::MAX_SCAN_POINTS.to_string(),
                found: rows.to_string(),
            },
        ));
    }
    Ok(())
}

/// `numpy.asarray(obj, dtype=dtype)`; a failure (ragged lists, strings, objects that are not
/// numbers) is a `ShapeError` naming `what`.
fn as_array<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    dtype: &str,
    what: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let np = py.import("numpy")?;
    let kwargs = pyo3::types::PyDict::new(py);
    kwargs.set_item("dtype", np.getattr(dtype)?)?;
    np.getattr("asarray")?
        .call((obj,), Some(&kwargs))
        .map_err(|e| {
            py_err(
                py,
                Error::shape(
                    what,
                    format!("a numeric array convertible to {dtype}"),
                    e.value(py).to_string(),
                ),
            )
        })
}

/// The dtype kind of an array-like (`"f"`, `"i"`, `"O"`, …), or `None` when it is not an array.
fn dtype_kind(obj: &Bound<'_, PyAny>) -> Option<String> {
    obj.getattr("dtype").ok()?.getattr("kind").ok()?.extract().ok()
}

/// Builds a scan from an `(N, 3)`, `(N, 4)` or `(N, 5)` float array (x, y, z[, intensity[, ring]]),
/// in any memory layout (C or Fortran order, strided or reversed views: values are read by index,
/// never by assuming C order). Any other dtype is converted with `numpy.asarray(points,
/// dtype=float32)` first (so float32 input is not copied twice); object and string arrays are a
/// `ShapeError`. More rows than [`fidnet::limits::MAX_SCAN_POINTS`] are refused before any copy.
fn scan_from_array(py: Python<'_>, points: &Bound<'_, PyAny>) -> PyResult<Scan> {
    let expected = "an (N, 3), (N, 4) or (N, 5) array";
    if let Some(shape) = declared_shape(points) {
        if shape.len() != 2 || !(3..=5).contains(&shape[1]) {
            return Err(py_err(py, Error::shape(ARRAY_SOURCE, expected, fmt_shape(&shape))));
        }
        check_points_limit(py, shape[0])?;
    }
    if let Some(kind) = dtype_kind(points) {
        if !matches!(kind.as_str(), "f" | "i" | "u" | "b") {
            let dtype: String = points.getattr("dtype")?.str()?.extract()?;
            return Err(py_err(
                py,
                Error::shape(ARRAY_SOURCE, "a numeric (float or integer) array", format!("dtype {dtype}")),
            ));
        }
    }
    let arr = match points.cast::<PyArray2<f32>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let converted = as_array(py, points, "float32", ARRAY_SOURCE)?;
            match converted.cast_into::<PyArray2<f32>>() {
                Ok(a) => a,
                Err(e) => {
                    let shape: Vec<usize> = e
                        .into_inner()
                        .cast_into::<numpy::PyUntypedArray>()
                        .map(|a| a.shape().to_vec())
                        .unwrap_or_default();
                    return Err(py_err(py, Error::shape(ARRAY_SOURCE, expected, fmt_shape(&shape))));
                }
            }
        }
    };
    let ro = arr.readonly();
    let view = ro.as_array();
    let (n, cols) = view.dim();
    if !(3..=5).contains(&cols) {
        return Err(py_err(py, Error::shape(ARRAY_SOURCE, expected, fmt_shape(&[n, cols]))));
    }
    check_points_limit(py, n)?;
    // ndarray's `as_slice` is Some only in standard (C) order; numpy's would also take Fortran order,
    // whose flat values are column after column.
    let points: Vec<[f32; 4]> = match (cols, view.as_slice()) {
        (4, Some(flat)) => bytemuck::cast_slice::<f32, [f32; 4]>(flat).to_vec(),
        _ => view
            .rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2], if cols >= 4 { r[3] } else { 0.0 }])
            .collect(),
    };
    let ring = if cols == 5 {
        let mut ring = Vec::with_capacity(n);
        for (i, &v) in view.column(4).iter().enumerate() {
            if v.is_nan() || v < 0.0 || v.fract() != 0.0 || v > u16::MAX as f32 {
                return Err(py_err(
                    py,
                    Error::format(
                        Path::new(ARRAY_SOURCE),
                        format!("point {i}: ring value {v} is not an integer in 0..=65535"),
                    ),
                ));
            }
            ring.push(v as u16);
        }
        Some(ring)
    } else {
        None
    };
    if points.is_empty() {
        return Err(py_err(
            py,
            Error::UnusableScan {
                path: ARRAY_SOURCE.into(),
                msg: "the scan contains no points".into(),
            },
        ));
    }
    Ok(Scan {
        points,
        ring,
        source: PathBuf::from(ARRAY_SOURCE),
    })
}

fn fmt_shape(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        s => format!(
            "({})",
            s.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A scan as an `(N, 4)` float32 array, or `(N, 5)` with the ring as the fifth column when the file
/// carries one.
fn scan_to_array(py: Python<'_>, scan: Scan) -> Bound<'_, PyArray2<f32>> {
    let n = scan.points.len();
    match scan.ring {
        None => {
            let flat: Vec<f32> = bytemuck::cast_vec(scan.points);
            Array2::from_shape_vec((n, 4), flat)
                .expect("n × 4 values")
                .into_pyarray(py)
        }
        Some(ring) => {
            let mut flat = Vec::with_capacity(n * 5);
            for (p, r) in scan.points.iter().zip(&ring) {
                flat.extend_from_slice(p);
                flat.push(*r as f32);
            }
            Array2::from_shape_vec((n, 5), flat)
                .expect("n × 5 values")
                .into_pyarray(py)
        }
    }
}

/// A `u32` label array from any integer array-like (`numpy.asarray(labels)` when it is not a
/// uint32 array already), in any memory layout; values are copied once. Not one-dimensional, not
/// integers (floats, strings, objects), a negative value or one above 2^32 − 1 (which a cast would
/// wrap) are errors naming `what`, as is more values than a `.label` file may hold.
fn labels_from_array(py: Python<'_>, labels: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<u32>> {
    if let Some(shape) = declared_shape(labels) {
        if shape.len() != 1 {
            return Err(py_err(py, Error::shape(what, "an (N,) array", fmt_shape(&shape))));
        }
        check_labels_limit(py, shape[0], what)?;
    }
    let arr = match labels.cast::<PyArray1<u32>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let np = py.import("numpy")?;
            let a = np.getattr("asarray")?.call1((labels,)).map_err(|e| {
                py_err(py, Error::shape(what, "an integer array", e.value(py).to_string()))
            })?;
            let shape: Vec<usize> = a.getattr("shape")?.extract()?;
            if shape.len() != 1 {
                return Err(py_err(py, Error::shape(what, "an (N,) array", fmt_shape(&shape))));
            }
            check_labels_limit(py, shape[0], what)?;
            let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
            if kind != "u" && kind != "i" && kind != "b" {
                let dtype: String = a.getattr("dtype")?.str()?.extract()?;
                return Err(py_err(
                    py,
                    Error::shape(what, "an integer array", format!("dtype {dtype}")),
                ));
            }
            if shape[0] > 0 && kind != "b" {
                let min: i128 = a.call_method0("min")?.call_method0("__int__")?.extract()?;
                let max: i128 = a.call_method0("max")?.call_method0("__int__")?.extract()?;
                if min < 0 || max > u32::MAX as i128 {
                    let bad = if min < 0 { min } else { max };
                    return Err(py_err(
                        py,
                        Error::format(
                            Path::new(what),
                            format!("label value {bad} is not in 0..=4294967295 (a .label value is a uint32)"),
                        ),
                    ));
                }
            }
            a.call_method1("astype", (np.getattr("uint32")?,))?
                .cast_into::<PyArray1<u32>>()
                .map_err(PyErr::from)?
        }
    };
    let ro = arr.readonly();
    let view = ro.as_array();
    Ok(match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    })
}

/// Refuses more labels than a `.label` file may hold ([`fidnet::limits::MAX_LABEL_BYTES`]).
fn check_labels_limit(py: Python<'_>, n: usize, what: &str) -> PyResult<()> {
    let limit = fidnet::limits::MAX_LABEL_BYTES as usize / 4;
    if n > limit {
        return Err(py_err(
            py,
            Error::Limit {
                what: format!("{what}: labels in the array"),
                limit: limit.to_string(),
                found: n.to_string(),
            },
        ));
    }
    Ok(())
}

fn u32_array(py: Python<'_>, v: Vec<u32>) -> Bound<'_, PyArray1<u32>> {
    v.into_pyarray(py)
}

// ---------------------------------------------------------------------------------------------
// Segmenter

/// One model on one device, set up once and reused for every scan (thread-safe).
///
/// Segmenter(weights=None, device="auto", precision="f32", sensor="hdl64", post="nla", *, height=None,
/// width=None, fov_up=None, fov_down=None, remission_scale=None, projection="auto", format=None,
/// knn_k=5, knn_search=5, knn_sigma=1.0, knn_cutoff=1.0, adapter=None, capacity=200000, seed=0,
/// tune_cache=None)
///
/// The parameters are the flags of `fidnet segment`, with the same defaults. weights: a safetensors
/// file, "random" (released shapes, seeded by seed), or None for the bundled demo model. device:
/// "auto" (a real GPU when there is one, else the CPU's fast executor; a CPU rasteriser such as lavapipe only
/// when asked for), "gpu" or "cpu"; adapter: a GPU whose name contains this. precision: GPU activation
/// storage, "f32" or "f16". sensor: a preset (hdl64, hdl32e, vlp32c, os1-64) that height, width,
/// fov_up, fov_down (degrees) and remission_scale override; projection: "auto", "spherical" or "ring".
/// post: "nla", "knn" (knn_k, knn_search, knn_sigma, knn_cutoff) or "none". format: the scan format
/// for segment_file instead of guessing from the extension. capacity: points a GPU segmenter is sized
/// for (grown automatically for larger scans). tune_cache: the tune cache file (`fidnet tune` writes
/// it; None: $XDG_CACHE_HOME/fidnet/tune.tsv) whose kernel choices for the adapter a GPU segmenter
/// follows; a damaged one gives a UserWarning and the default kernels.
///
/// Raises SettingError (a bad setting), FileError or WeightsError (the weights), GpuUnavailableError
/// (device="gpu" without a usable adapter), GpuError.
#[pyclass(module = "fidnet", frozen, subclass, name = "Segmenter")]
struct PySegmenter {
    /// The pipeline and its point capacity (GPU; `u32::MAX` on the CPU); replaced when a scan
    /// exceeds the capacity.
    pipe: RwLock<(Arc<Pipeline>, u32)>,
    format: Option<ScanFormat>,
    weights: String,
    device_name: String,
}

/// Loads `weights` like the CLI's `--weights`: `None` is the bundled demo model, `"random"` the released
/// shapes with seeded random weights, anything else a safetensors file.
fn load_model(weights: Option<&Path>, seed: u64) -> fidnet::Result<(Model, String)> {
    match weights {
        None => Ok((Model::demo()?, fidnet::model::DEMO_NAME.to_string())),
        Some(p) => {
            let spec = p.to_string_lossy().into_owned();
            Ok((Model::load_spec(&spec, seed)?, spec))
        }
    }
}

/// The library's front-door options for the Python settings (the CPU runs the fast executor in f32;
/// `precision` is GPU activation storage).
fn open_options(
    device: Device,
    adapter: Option<String>,
    precision: Precision,
    post: PostProcess,
    capacity: u32,
    tune_cache: Option<PathBuf>,
) -> OpenOptions {
    OpenOptions {
        device: match device {
            Device::Auto => DeviceChoice::Auto,
            Device::Gpu => DeviceChoice::Gpu,
            Device::Cpu => DeviceChoice::Cpu,
        },
        adapter,
        precision: match (device, precision) {
            (Device::Cpu, _) | (_, Precision::F32) => PrecisionChoice::F32,
            (_, Precision::F16) => PrecisionChoice::F16,
        },
        cpu_executor: fidnet::cpu::CpuExecutor::Fast,
        post,
        tune: tune_cache.map_or(TuneSource::DefaultCache, TuneSource::Cache),
        capacity,
    }
}

impl PySegmenter {
    fn pipeline(&self) -> Arc<Pipeline> {
        self.pipe
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .0
            .clone()
    }

    /// The pipeline for a scan of `n` points (the library's pipeline grows its GPU segmenter for a
    /// larger scan itself).
    fn pipeline_for(&self, _n: usize) -> fidnet::Result<Arc<Pipeline>> {
        Ok(self.pipeline())
    }

    fn run(
        &self,
        py: Python<'_>,
        scan: Scan,
        want_logits: bool,
    ) -> PyResult<fidnet::pipeline::Segmentation> {
        py.detach(|| {
            let pipe = self.pipeline_for(scan.points.len())?;
            pipe.segment(&scan, want_logits)
        })
        .or_py(py)
    }

    fn labels_out<'py>(
        &self,
        py: Python<'py>,
        learning: Vec<u32>,
        return_learning: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let ids = fidnet::io::output::to_original_ids(&learning).or_py(py)?;
        let ids = u32_array(py, ids).into_any();
        if return_learning {
            Ok((ids, u32_array(py, learning)).into_pyobject(py)?.into_any())
        } else {
            Ok(ids)
        }
    }
}

#[pymethods]
impl PySegmenter {
    #[new]
    #[pyo3(signature = (
        weights=None, device="auto", precision="f32", sensor="hdl64", post="nla", *,
        height=None, width=None, fov_up=None, fov_down=None, remission_scale=None,
        projection="auto", format=None, knn_k=5, knn_search=5, knn_sigma=1.0, knn_cutoff=1.0,
        adapter=None, capacity=200_000, seed=0, tune_cache=None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        weights: Option<PathBuf>,
        device: &str,
        precision: &str,
        sensor: &str,
        post: &str,
        height: Option<u32>,
        width: Option<u32>,
        fov_up: Option<f32>,
        fov_down: Option<f32>,
        remission_scale: Option<f32>,
        projection: &str,
        format: Option<&str>,
        knn_k: usize,
        knn_search: usize,
        knn_sigma: f32,
        knn_cutoff: f32,
        adapter: Option<String>,
        capacity: u32,
        seed: u64,
        tune_cache: Option<PathBuf>,
    ) -> PyResult<Self> {
        let sensor = SensorOptions {
            sensor: sensor.to_string(),
            height,
            width,
            fov_up,
            fov_down,
            remission_scale,
            projection: projection.to_string(),
        }
        .build()
        .or_py(py)?;
        let mut post: PostProcess = post.parse().or_py(py)?;
        if let PostProcess::Knn(_) = post {
            post = PostProcess::Knn(KnnParams {
                k: knn_k,
                search: knn_search,
                sigma: knn_sigma,
                cutoff: knn_cutoff,
            });
        }
        post.validate().or_py(py)?;
        let precision = parse_precision(precision).or_py(py)?;
        let device = parse_device(device).or_py(py)?;
        let format = parse_format(format).or_py(py)?;
        if capacity == 0 {
            return Err(py_err(
                py,
                Error::InvalidSetting("capacity must be at least one point".into()),
            ));
        }
        if device != Device::Cpu {
            quiet_headless_vulkan(py)?;
        }
        let weights_path = weights.clone();
        let (pipe, weights, note) = py
            .detach(
                move || -> fidnet::Result<(Pipeline, String, Option<String>)> {
                    let (model, name) = load_model(weights_path.as_deref(), seed)?;
                    let options =
                        open_options(device, adapter, precision, post, capacity, tune_cache);
                    let opened = Pipeline::open(model, sensor, &options)?;
                    Ok((opened.pipeline, name, opened.notes.into_iter().next()))
                },
            )
            .or_py(py)?;
        if let Some(note) = note {
            PyErr::warn(
                py,
                &py.get_type::<pyo3::exceptions::PyUserWarning>(),
                &std::ffi::CString::new(note).unwrap_or_default(),
                1,
            )?;
        }
        let device_name = match pipe.gpu_context() {
            Some(ctx) => format!("GPU: {}", ctx.describe()),
            None => "CPU (fast executor)".to_string(),
        };
        let capacity = if pipe.gpu_context().is_some() {
            capacity
        } else {
            u32::MAX
        };
        Ok(PySegmenter {
            pipe: RwLock::new((Arc::new(pipe), capacity)),
            format,
            weights,
            device_name,
        })
    }

    /// Segments one scan given as an `(N, 3)`, `(N, 4)` or `(N, 5)` float32 array (x, y, z[,
    /// intensity[, ring]]): an `(N,)` uint32 array of SemanticKITTI ids (what a `.label` file holds),
    /// or `(ids, learning_classes)` with `return_learning=True`.
    #[pyo3(signature = (points, *, return_learning=false))]
    fn segment<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        return_learning: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let scan = scan_from_array(py, points)?;
        let seg = self.run(py, scan, false)?;
        self.labels_out(py, seg.point_labels, return_learning)
    }

    /// Reads and segments the scan at `path` (format from the name, or `format`, or the Segmenter's).
    #[pyo3(signature = (path, *, format=None, return_learning=false))]
    fn segment_file<'py>(
        &self,
        py: Python<'py>,
        path: PathBuf,
        format: Option<&str>,
        return_learning: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let format = match parse_format(format).or_py(py)? {
            Some(f) => Some(f),
            None => self.format,
        };
        let seg = py
            .detach(|| {
                let scan = fidnet::io::scan::read_scan(&path, format)?;
                let pipe = self.pipeline_for(scan.points.len())?;
                pipe.segment(&scan, false)
            })
            .or_py(py)?;
        self.labels_out(py, seg.point_labels, return_learning)
    }

    /// The network's logits for one scan, a `(classes, H, W)` float32 array.
    fn logits<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let scan = scan_from_array(py, points)?;
        let seg = self.run(py, scan, true)?;
        let l = seg
            .logits
            .ok_or_else(|| py_err(py, Error::Internal("logits were not returned".into())))?;
        Ok(
            Array3::from_shape_vec((l.channels, l.height, l.width), l.data)
                .map_err(|e| py_err(py, Error::Internal(e.to_string())))?
                .into_pyarray(py),
        )
    }

    /// The network's input for one scan (CPU reference): a `(C, H, W)` float32 array, C = 8 (x/50,
    /// y/50, z/3, remission, range/80, normals) for models with normals, else 5.
    fn project<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let scan = scan_from_array(py, points)?;
        let pipe = self.pipeline();
        let input = py
            .detach(|| {
                fidnet::io::scan::check_rings(&scan, pipe.sensor())?;
                let p = fidnet::stages::projection::project(&scan, pipe.sensor())?;
                fidnet::stages::projection::ensure_usable(&scan, p.stats.filled_pixels)?;
                Ok(fidnet::stages::projection::build_input(
                    &p,
                    pipe.sensor(),
                    pipe.model().net.wants_normals(),
                ))
            })
            .or_py(py)?;
        Ok(
            Array3::from_shape_vec((input.channels, input.height, input.width), input.data)
                .map_err(|e| py_err(py, Error::Internal(e.to_string())))?
                .into_pyarray(py),
        )
    }

    /// Where the network runs: `"CPU (fast executor)"` or `"GPU: <adapter> (<backend>)"`.
    #[getter]
    fn device(&self) -> String {
        self.device_name.clone()
    }

    /// The convolution kernel of every GPU layer as `(layer, shape, variant, tuned)`: the tune cache's
    /// choice for this adapter and layer shape (the cache's second column), else the default (`tuned`
    /// False). Empty on the CPU.
    #[getter]
    fn kernels(&self) -> Vec<(String, String, String, bool)> {
        self.pipeline()
            .kernel_variants()
            .into_iter()
            .map(|v| (v.layer, v.shape, v.variant, v.tuned))
            .collect()
    }

    /// Whether the network runs on a GPU (lavapipe included).
    #[getter]
    fn is_gpu(&self) -> bool {
        self.pipeline().gpu_context().is_some()
    }

    /// The weights: `"demo"`, `"random"` or the file given.
    #[getter]
    fn weights(&self) -> String {
        self.weights.clone()
    }

    /// The sensor preset name (with ` (custom)` when overridden).
    #[getter]
    fn sensor(&self) -> String {
        self.pipeline().sensor().name.clone()
    }

    /// The range image's `(height, width)`.
    #[getter]
    fn image_size(&self) -> (u32, u32) {
        let p = self.pipeline();
        (p.sensor().height, p.sensor().width)
    }

    /// The post-processing: `nla`, `knn` or `none`.
    #[getter]
    fn post(&self) -> String {
        self.pipeline().post().to_string()
    }

    /// Trainable parameters of the model.
    #[getter]
    fn parameters(&self) -> usize {
        self.pipeline().model().net.trainable_params
    }

    /// Number of classes the model predicts.
    #[getter]
    fn num_classes(&self) -> usize {
        self.pipeline().model().net.classes
    }

    fn __repr__(&self) -> String {
        let p = self.pipeline();
        format!(
            "fidnet.Segmenter(weights={:?}, device={:?}, sensor={:?}, image={}x{}, post={:?})",
            self.weights,
            self.device_name,
            p.sensor().name,
            p.sensor().height,
            p.sensor().width,
            p.post().to_string()
        )
    }
}

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not set" on headless machines;
/// like the CLI, give them a private runtime folder when there is none (through `os.environ`, so that
/// Python sees it too).
fn quiet_headless_vulkan(py: Python<'_>) -> PyResult<()> {
    let os = py.import("os")?;
    let environ = os.getattr("environ")?;
    if environ.contains("XDG_RUNTIME_DIR")? {
        return Ok(());
    }
    let dir = std::env::temp_dir().join(format!("fidnet-runtime-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_ok() {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
        }
        environ.set_item("XDG_RUNTIME_DIR", dir.to_string_lossy().into_owned())?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Files and evaluation

/// Reads a scan file: `(N, 4)` float32 (x, y, z, intensity as stored), or `(N, 5)` with the ring.
#[pyfunction]
#[pyo3(signature = (path, format=None))]
fn read_scan<'py>(
    py: Python<'py>,
    path: PathBuf,
    format: Option<&str>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let format = parse_format(format).or_py(py)?;
    let scan = py
        .detach(|| fidnet::io::scan::read_scan(&path, format))
        .or_py(py)?;
    Ok(scan_to_array(py, scan))
}

/// Parses a scan held in memory; `name` gives the format (from its extension) and names it in errors.
#[pyfunction]
#[pyo3(signature = (data, name, format=None))]
fn parse_scan<'py>(
    py: Python<'py>,
    data: &Bound<'py, PyBytes>,
    name: PathBuf,
    format: Option<&str>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let format = parse_format(format).or_py(py)?;
    let bytes = data.as_bytes();
    let scan = py
        .detach(|| fidnet::io::scan::read_scan_bytes(bytes, format, &name))
        .or_py(py)?;
    Ok(scan_to_array(py, scan))
}

/// Reads a `.label` file: `(N,)` uint32, one value per point (`instance << 16 | semantic id`).
#[pyfunction]
fn read_label<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let v = py.detach(|| fidnet::io::scan::read_labels(&path)).or_py(py)?;
    Ok(u32_array(py, v))
}

/// Writes a `.label` file atomically, creating its folder; a name with the ending of another file
/// fidnet reads (`.bin`, `.pcd`, `.ply`, `.mcap`, `.safetensors`) is refused. `labels` are `.label` values
/// (SemanticKITTI ids, as `Segmenter.segment` returns), or learning classes 0–19 with `learning=True`
/// (converted with the learning-map inverse, as `fidnet segment` does).
#[pyfunction]
#[pyo3(signature = (path, labels, *, learning=false))]
fn write_label(
    py: Python<'_>,
    path: PathBuf,
    labels: &Bound<'_, PyAny>,
    learning: bool,
) -> PyResult<()> {
    fidnet::io::batch::refuse_input_kind(&path, "labels", Some(".label")).or_py(py)?;
    let v = labels_from_array(py, labels, "labels")?;
    py.detach(|| {
        if learning {
            fidnet::io::output::write_predictions(&path, &v)
        } else {
            if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                fidnet::io::fsutil::create_dir_all(parent)?;
            }
            fidnet::io::scan::write_labels(&path, &v)
        }
    })
    .or_py(py)
}

/// `fidnet eval` on files or folders: (JSON report as `fidnet eval --json` writes it, table as printed).
#[pyfunction]
#[pyo3(signature = (gt, pred, scans=None, unknown_ids="error"))]
fn _evaluate_paths(
    py: Python<'_>,
    gt: PathBuf,
    pred: PathBuf,
    scans: Option<PathBuf>,
    unknown_ids: &str,
) -> PyResult<(String, String)> {
    let policy: fidnet::tools::eval::UnknownIds = unknown_ids.parse().or_py(py)?;
    let r = py
        .detach(|| fidnet::tools::eval::evaluate_with(&gt, &pred, scans.as_deref(), policy))
        .or_py(py)?;
    Ok((r.to_json(), r.table()))
}

/// The evaluation of two label arrays (`.label` values), as one scan: (JSON of the overall
/// statistics, table).
#[pyfunction]
#[pyo3(signature = (gt, pred, unknown_ids="error"))]
fn _evaluate_arrays(
    py: Python<'_>,
    gt: &Bound<'_, PyAny>,
    pred: &Bound<'_, PyAny>,
    unknown_ids: &str,
) -> PyResult<(String, String)> {
    let policy: fidnet::tools::eval::UnknownIds = unknown_ids.parse().or_py(py)?;
    let g = labels_from_array(py, gt, "gt")?;
    let p = labels_from_array(py, pred, "pred")?;
    let c = py
        .detach(|| {
            fidnet::tools::eval::check_ids(&g, Path::new("gt"), policy)?;
            fidnet::tools::eval::check_ids(&p, Path::new("pred"), policy)?;
            let mut c = fidnet::tools::eval::Confusion::new();
            c.add(&g, &p)?;
            Ok(c)
        })
        .or_py(py)?;
    Ok((c.to_json(), c.table()))
}

/// The scans named by a file or folder, in the order `fidnet segment` processes them.
#[pyfunction]
fn list_scans(py: Python<'_>, path: PathBuf) -> PyResult<Vec<PathBuf>> {
    py.detach(|| fidnet::io::output::list_scans(&path)).or_py(py)
}

/// The `.label` path `fidnet segment --out OUT` writes for `scan`.
#[pyfunction]
fn label_path(scan: PathBuf, out: PathBuf) -> PathBuf {
    fidnet::io::output::label_path(&scan, &out)
}

/// Ground truth beside a scan (`NAME.label`, or `../labels/NAME.label` in a sequence), if any.
#[pyfunction]
fn gt_label_for(scan: PathBuf) -> Option<PathBuf> {
    fidnet::io::output::gt_label_for(&scan)
}

/// Segments `scan` (a path) and writes its `.label` under `out` exactly as `fidnet segment` does
/// (learning-map inverse, atomic write, folders created); returns (label path, points). Used by
/// `fidnet.ray` after [`_plan`]; the GIL is released for all of it.
#[pyfunction]
#[pyo3(signature = (segmenter, scan, out, data=None))]
fn _label_one(
    py: Python<'_>,
    segmenter: &Bound<'_, PySegmenter>,
    scan: PathBuf,
    out: PathBuf,
    data: Option<&Bound<'_, PyBytes>>,
) -> PyResult<(PathBuf, usize)> {
    let seg = segmenter.get();
    let bytes = data.map(|d| d.as_bytes());
    py.detach(|| -> fidnet::Result<(PathBuf, usize)> {
        let s = match bytes {
            Some(b) => fidnet::io::scan::read_scan_bytes(b, seg.format, &scan)?,
            None => fidnet::io::scan::read_scan(&scan, seg.format)?,
        };
        let pipe = seg.pipeline_for(s.points.len())?;
        let result = pipe.segment(&s, false)?;
        let label = fidnet::io::output::label_path(&scan, &out);
        fidnet::io::output::write_predictions(&label, &result.point_labels)?;
        Ok((label, s.points.len()))
    })
    .or_py(py)
}

/// Plans the `.label` outputs of `scans` under `out` as `fidnet segment` does before any work: no two
/// scans writing one file, no output over an input (a scan, its ground truth, the weight file);
/// returns the label paths.
#[pyfunction]
#[pyo3(signature = (scans, out, weights=None))]
fn _plan(
    py: Python<'_>,
    scans: Vec<PathBuf>,
    out: PathBuf,
    weights: Option<PathBuf>,
) -> PyResult<Vec<PathBuf>> {
    let other: Vec<PathBuf> = weights
        .into_iter()
        .filter(|w| w.as_os_str() != "random" && w.as_os_str() != fidnet::model::DEMO_NAME)
        .collect();
    py.detach(|| fidnet::io::batch::plan(&scans, &out, &OutputKinds::default(), &other))
        .or_py(py)
        .map(|jobs| jobs.into_iter().map(|j| j.label).collect())
}

/// Removes the temporary files interrupted fidnet writes (of processes no longer running) left in
/// `dirs`, never one of `inputs`; returns how many.
#[pyfunction]
#[pyo3(signature = (dirs, inputs=Vec::new()))]
fn _remove_stale_temps(py: Python<'_>, dirs: Vec<PathBuf>, inputs: Vec<PathBuf>) -> usize {
    py.detach(|| {
        dirs.iter()
            .map(|d| fidnet::io::fsutil::remove_stale_temps(d, &inputs))
            .sum()
    })
}

/// Learning class (0–19) of each `.label` value (`learning_map[value & 0xFFFF]`).
#[pyfunction]
fn to_learning<'py>(
    py: Python<'py>,
    labels: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let v = labels_from_array(py, labels, "labels")?;
    let out: Vec<u32> = v.iter().map(|&l| fidnet::tools::eval::learning_class(l)).collect();
    Ok(u32_array(py, out))
}

/// SemanticKITTI id of each learning class (the learning-map inverse); a class above 19 is an error.
#[pyfunction]
fn to_original<'py>(
    py: Python<'py>,
    learning: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let v = labels_from_array(py, learning, "learning")?;
    let out = fidnet::io::output::to_original_ids(&v).or_py(py)?;
    Ok(u32_array(py, out))
}

#[pymodule]
fn _fidnet(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySegmenter>()?;
    m.add_function(wrap_pyfunction!(read_scan, m)?)?;
    m.add_function(wrap_pyfunction!(parse_scan, m)?)?;
    m.add_function(wrap_pyfunction!(read_label, m)?)?;
    m.add_function(wrap_pyfunction!(write_label, m)?)?;
    m.add_function(wrap_pyfunction!(_evaluate_paths, m)?)?;
    m.add_function(wrap_pyfunction!(_evaluate_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(list_scans, m)?)?;
    m.add_function(wrap_pyfunction!(label_path, m)?)?;
    m.add_function(wrap_pyfunction!(gt_label_for, m)?)?;
    m.add_function(wrap_pyfunction!(_label_one, m)?)?;
    m.add_function(wrap_pyfunction!(_plan, m)?)?;
    m.add_function(wrap_pyfunction!(_remove_stale_temps, m)?)?;
    m.add_function(wrap_pyfunction!(to_learning, m)?)?;
    m.add_function(wrap_pyfunction!(to_original, m)?)?;
    m.add(
        "CLASS_NAMES",
        fidnet::classes::NAMES
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>(),
    )?;
    m.add(
        "LEARNING_MAP_INV",
        fidnet::classes::LEARNING_MAP_INV.to_vec(),
    )?;
    m.add("SENSOR_PRESETS", PRESET_NAMES.to_vec())?;
    m.add("SCAN_FORMATS", ScanFormat::NAMES.to_vec())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
