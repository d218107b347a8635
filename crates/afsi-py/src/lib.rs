//! PyO3 bindings of afsi-core: array conversion, error mapping and GIL release only.
//! The numerics live in afsi-core; validation that needs Python (dtype conversion, friendly
//! shapes) lives in python/afsi/core.py.
//!
//! Every error raised here is a [`CoreError`] subclass (a `ValueError`), one class per kind of
//! core error; python/afsi/errors.py re-exports them.

use std::borrow::Cow;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use afsi_core::{CoreError, Kernel};
use numpy::ndarray::Dim;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

/// The Python exception classes of the core's errors, one per kind (module `afsi._core`).
mod exc {
    use pyo3::create_exception;
    use pyo3::exceptions::PyValueError;

    create_exception!(afsi._core, CoreError, PyValueError, "An error of the coupling core (bad arguments to a core routine).");
    create_exception!(afsi._core, GridError, CoreError, "A background grid that cannot be built (bounds, cell counts, order).");
    create_exception!(afsi._core, DofMapError, CoreError, "A DoF coordinate that is not a lattice point, or a DoF map that does not fit the grid.");
    create_exception!(
        afsi._core,
        OutsideBoxError,
        CoreError,
        "Lagrangian points outside the fluid box: the message names the first one, its position and the box; \
         `index` is its row and `count` the number of points outside."
    );
    create_exception!(afsi._core, KernelError, CoreError, "An unknown delta kernel name.");
    create_exception!(afsi._core, ShapeError, CoreError, "Array lengths or shapes that do not fit the grid or each other.");
    create_exception!(afsi._core, SolverError, CoreError, "A linear solver that cannot be set up or applied.");
}

/// The one place where core errors become Python exceptions: one class per kind.
fn err(e: CoreError) -> PyErr {
    let msg = e.to_string();
    match e {
        CoreError::InvalidGrid(_) => exc::GridError::new_err(msg),
        CoreError::UnknownKernel(_) => exc::KernelError::new_err(msg),
        CoreError::NotOnLattice(_) | CoreError::InvalidDofMap(_) => exc::DofMapError::new_err(msg),
        CoreError::Shape(_) => exc::ShapeError::new_err(msg),
        CoreError::Solver(_) => exc::SolverError::new_err(msg),
        CoreError::PointOutsideBox { index, count, .. } => Python::attach(|py| {
            let e = exc::OutsideBoxError::new_err(msg);
            let v = e.value(py);
            match v.setattr("index", index).and_then(|_| v.setattr("count", count)) {
                Ok(()) => e,
                Err(other) => other,
            }
        }),
    }
}

/// An argument the bindings refuse before the core sees it (the base class: no core kind).
fn bad_argument(msg: String) -> PyErr {
    exc::CoreError::new_err(msg)
}

fn kernel(name: &str) -> PyResult<Kernel> {
    Kernel::from_name(name).map_err(err)
}

/// The array's data as a slice: borrowed when C-contiguous, copied otherwise.
fn data<'a, D: numpy::ndarray::Dimension>(a: &'a numpy::PyReadonlyArray<'_, f64, D>) -> Cow<'a, [f64]> {
    match a.as_slice() {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(a.as_array().iter().copied().collect()),
    }
}

/// Runs `f` on an `n`-thread pool (cached per n), or on rayon's global pool for `None`.
fn on_pool<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    let Some(n) = threads else { return Ok(f()) };
    if n == 0 {
        return Err(bad_argument("threads must be at least 1".into()));
    }
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let pool = {
        // A poisoned lock (a panic while it was held) leaves the map intact: keep using it.
        let mut pools = POOLS.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
        match pools.get(&n) {
            Some(p) => p.clone(),
            None => {
                let p = Arc::new(
                    rayon::ThreadPoolBuilder::new().num_threads(n).build().map_err(|e| bad_argument(format!("cannot start {n} threads: {e}")))?,
                );
                pools.insert(n, p.clone());
                p
            }
        }
    };
    Ok(pool.install(f))
}

fn check_points(grid: &afsi_core::Grid, points: &PyReadonlyArray2<'_, f64>) -> PyResult<()> {
    let cols = points.shape()[1];
    if cols != grid.dim() {
        return Err(err(CoreError::Shape(format!("points must have shape (m, {d}) for a {d}D grid, got (m, {cols})", d = grid.dim()))));
    }
    Ok(())
}

fn matrix<'py>(py: Python<'py>, v: Vec<f64>, rows: usize, cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    v.into_pyarray(py).reshape([rows, cols])
}

/// The background grid and the lattice of its velocity DoF points.
#[pyclass(name = "Grid", module = "afsi._core", frozen)]
struct PyGrid {
    inner: afsi_core::Grid,
}

#[pymethods]
impl PyGrid {
    #[new]
    #[pyo3(signature = (lower, upper, cells, order = 2))]
    fn new(lower: Vec<f64>, upper: Vec<f64>, cells: Vec<usize>, order: usize) -> PyResult<Self> {
        Ok(PyGrid { inner: afsi_core::Grid::new(&lower, &upper, &cells, order).map_err(err)? })
    }
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    #[getter]
    fn order(&self) -> usize {
        self.inner.order()
    }
    #[getter]
    fn lower<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.lower())
    }
    #[getter]
    fn upper<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.upper())
    }
    #[getter]
    fn cells<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.cells())
    }
    #[getter]
    fn shape<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.shape())
    }
    #[getter]
    fn spacing<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.inner.spacing())
    }
    #[getter]
    fn num_nodes(&self) -> usize {
        self.inner.num_nodes()
    }
    #[getter]
    fn lattice_cell_volume(&self) -> f64 {
        self.inner.lattice_cell_volume()
    }
    #[pyo3(signature = (coords, tol = afsi_core::DEFAULT_LOCATE_TOL))]
    fn locate<'py>(&self, py: Python<'py>, coords: PyReadonlyArray2<'py, f64>, tol: f64) -> PyResult<Bound<'py, PyArray1<i64>>> {
        check_points(&self.inner, &coords)?;
        let c = data(&coords);
        let idx = py.detach(|| self.inner.locate(&c, tol)).map_err(err)?;
        Ok(usize_array(py, &idx))
    }
    fn node_coordinates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = py.detach(|| self.inner.node_coordinates());
        matrix(py, v, self.inner.num_nodes(), self.inner.dim())
    }
    fn __repr__(&self) -> String {
        let g = &self.inner;
        format!("Grid(lower={:?}, upper={:?}, cells={:?}, order={})", g.lower(), g.upper(), g.cells(), g.order())
    }
}

/// phi(r) of a 1D kernel, elementwise; r in lattice spacings.
#[pyfunction]
fn delta<'py>(py: Python<'py>, kernel_name: &str, r: PyReadonlyArrayDyn<'py, f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let k = kernel(kernel_name)?;
    let shape: Vec<usize> = r.shape().to_vec();
    let x = data(&r);
    let v: Vec<f64> = py.detach(|| x.iter().map(|&t| k.phi(t)).collect());
    v.into_pyarray(py).reshape(Dim(shape))
}

/// Support width of a kernel in lattice spacings.
/// `out = a out - b sum_i c_i x_i + plus` in place (afsi_core::combine).
#[pyfunction]
#[pyo3(signature = (out, a, b, terms, plus = None))]
fn combine(
    py: Python<'_>,
    out: Bound<'_, PyArray1<f64>>,
    a: f64,
    b: f64,
    terms: Vec<(f64, PyReadonlyArray1<'_, f64>)>,
    plus: Option<PyReadonlyArray1<'_, f64>>,
) -> PyResult<()> {
    let mut o = out.try_readwrite().map_err(|e| bad_argument(format!("combine: out is not writable: {e}")))?;
    let o = o.as_slice_mut().map_err(|_| bad_argument("combine: out must be contiguous".into()))?;
    let xs: Vec<(f64, &[f64])> = terms
        .iter()
        .map(|(w, x)| x.as_slice().map(|s| (*w, s)).map_err(|_| bad_argument("combine: the terms must be contiguous".into())))
        .collect::<PyResult<_>>()?;
    let p = match &plus {
        Some(p) => Some(p.as_slice().map_err(|_| bad_argument("combine: plus must be contiguous".into()))?),
        None => None,
    };
    py.detach(|| afsi_core::combine(o, a, b, &xs, p)).map_err(err)
}

/// A compiled pointwise kernel at every row of `inputs` (afsi_core::pointwise): `function` the
/// address of a C function `f(out, in, user_data)` reading one row and writing `sum(sizes)`
/// values (a symengine LLVM kernel's ctypes trampoline), `user_data` its data pointer. Returns
/// one `(n, sizes[k])` array per output.
#[pyfunction]
fn pointwise<'py>(
    py: Python<'py>,
    function: usize,
    user_data: usize,
    inputs: PyReadonlyArray2<'py, f64>,
    sizes: Vec<usize>,
) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
    if function == 0 {
        return Err(bad_argument("pointwise: a null function".into()));
    }
    let (n, nin) = (inputs.shape()[0], inputs.shape()[1]);
    let x = data(&inputs);
    let arrays: Vec<Bound<'py, PyArray2<f64>>> = sizes.iter().map(|&k| PyArray2::zeros(py, [n, k], false)).collect();
    {
        let mut rw = arrays.iter().map(|a| a.try_readwrite()).collect::<Result<Vec<_>, _>>().map_err(|e| bad_argument(format!("pointwise: {e}")))?;
        let mut outs = rw.iter_mut().map(|a| a.as_slice_mut()).collect::<Result<Vec<_>, _>>().map_err(|e| bad_argument(format!("pointwise: {e}")))?;
        // SAFETY: the caller (afsi.core.pointwise, for the materials' compiled kernels) passes a
        // symengine LLVM function of nin inputs and sum(sizes) outputs with its own user data; it
        // keeps no state between calls, so it is safe to call from several threads.
        let f: afsi_core::PointFn = unsafe { std::mem::transmute::<usize, afsi_core::PointFn>(function) };
        py.detach(|| unsafe { afsi_core::pointwise(f, user_data, &x, nin, &mut outs, &sizes) }).map_err(err)?;
    }
    Ok(arrays)
}

/// `out = scale x^T` of a 2D array (afsi_core::transpose).
#[pyfunction]
#[pyo3(signature = (x, scale = 1.0, out = None))]
fn transpose<'py>(
    py: Python<'py>,
    x: PyReadonlyArray2<'py, f64>,
    scale: f64,
    out: Option<Bound<'py, PyArray2<f64>>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (r, c) = (x.shape()[0], x.shape()[1]);
    let v = data(&x);
    into_out(py, out, [c, r], None, |dst, _| afsi_core::transpose(&v, r, c, scale, dst))
}

/// `max |x|` in one parallel pass, NaN when any value is NaN (afsi_core::max_abs).
#[pyfunction]
fn max_abs(py: Python<'_>, x: PyReadonlyArray1<'_, f64>) -> f64 {
    let v = data(&x);
    py.detach(|| afsi_core::max_abs(&v))
}

#[pyfunction]
fn kernel_width(kernel_name: &str) -> PyResult<usize> {
    Ok(kernel(kernel_name)?.width())
}

/// Points sorted once for repeated spreading and interpolation.
#[pyclass(name = "Plan", module = "afsi._core")]
struct PyPlan {
    inner: afsi_core::Plan,
}

impl PyPlan {
    fn build(
        py: Python<'_>,
        grid: &afsi_core::Grid,
        kernel_name: &str,
        points: &PyReadonlyArray2<'_, f64>,
        threads: Option<usize>,
    ) -> PyResult<afsi_core::Plan> {
        let k = kernel(kernel_name)?;
        check_points(grid, points)?;
        let x = data(points);
        py.detach(|| on_pool(threads, || afsi_core::Plan::new(grid, k, &x)))?.map_err(err)
    }

    fn interp<'py>(
        &self,
        py: Python<'py>,
        u: &PyReadonlyArray2<'py, f64>,
        threads: Option<usize>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let k = u.shape()[1];
        let uu = data(u);
        into_out(py, out, [self.inner.num_points(), k], threads, |dst, _| self.inner.interpolate_into(&uu, k, dst))
    }

    fn spread_<'py>(
        &self,
        py: Python<'py>,
        f: &PyReadonlyArray2<'py, f64>,
        threads: Option<usize>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let k = f.shape()[1];
        let ff = data(f);
        into_out(py, out, [self.inner.grid().num_nodes(), k], threads, |dst, zeroed| {
            if !zeroed {
                dst.fill(0.0);
            }
            self.inner.spread_add(&ff, k, dst)
        })
    }
}

/// An integer array (any shape) as indices, C order; a negative entry is the error `kind` of
/// "{what} {entry}".
fn as_indices<D: numpy::ndarray::Dimension>(
    a: &numpy::PyReadonlyArray<'_, i64, D>,
    what: &str,
    kind: fn(String) -> CoreError,
) -> PyResult<Vec<usize>> {
    a.as_array().iter().map(|&v| usize::try_from(v).map_err(|_| err(kind(format!("{what} {v}"))))).collect()
}

/// Indices as a NumPy int64 array.
/// Runs `fill(dst, zeroed)` with the GIL released on the caller's `out` array, or on a new
/// zeroed array of `shape` (then `zeroed` is true), and returns that array.
fn into_out<'py>(
    py: Python<'py>,
    out: Option<Bound<'py, PyArray2<f64>>>,
    shape: [usize; 2],
    threads: Option<usize>,
    fill: impl FnOnce(&mut [f64], bool) -> Result<(), CoreError> + Send,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (o, zeroed) = match out {
        Some(o) => (o, false),
        None => (PyArray2::zeros(py, shape, false), true),
    };
    {
        let mut rw = writable(&o, shape)?;
        let dst = rw.as_slice_mut().map_err(|e| err(CoreError::Shape(format!("out: {e}"))))?;
        py.detach(|| on_pool(threads, || fill(dst, zeroed)))?.map_err(err)?;
    }
    Ok(o)
}

/// `out` as a writable C-contiguous array of the given shape.
fn writable<'py>(out: &Bound<'py, PyArray2<f64>>, shape: [usize; 2]) -> PyResult<numpy::PyReadwriteArray2<'py, f64>> {
    if out.shape() != shape {
        return Err(err(CoreError::Shape(format!("out must have shape {shape:?}, got {:?}", out.shape()))));
    }
    if !out.is_c_contiguous() {
        return Err(err(CoreError::Shape("out must be C-contiguous".into())));
    }
    out.try_readwrite().map_err(|e| err(CoreError::Shape(format!("out: {e}"))))
}

/// Rows of a plan's interpolation weights: (nodes, weights).
type Stencils<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f64>>);

#[pymethods]
impl PyPlan {
    #[new]
    #[pyo3(signature = (grid, kernel, points, threads = None))]
    fn new(py: Python<'_>, grid: &PyGrid, kernel: &str, points: PyReadonlyArray2<'_, f64>, threads: Option<usize>) -> PyResult<Self> {
        Ok(PyPlan { inner: Self::build(py, &grid.inner, kernel, &points, threads)? })
    }
    /// Replaces the points and sorts them, reusing the plan's buffers.
    #[pyo3(signature = (points, threads = None))]
    fn set_points(&mut self, py: Python<'_>, points: PyReadonlyArray2<'_, f64>, threads: Option<usize>) -> PyResult<()> {
        check_points(self.inner.grid(), &points)?;
        let x = data(&points);
        let inner = &mut self.inner;
        py.detach(|| on_pool(threads, || inner.set_points(&x)))?.map_err(err)
    }
    #[getter]
    fn num_points(&self) -> usize {
        self.inner.num_points()
    }
    #[getter]
    fn kernel(&self) -> &'static str {
        self.inner.kernel().name()
    }
    #[getter]
    fn grid(&self) -> PyGrid {
        PyGrid { inner: self.inner.grid().clone() }
    }
    /// The sort: entry j is the input index of the j-th point in the plan's order.
    fn order<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        self.inner.order().iter().map(|&i| i as i64).collect::<Vec<_>>().into_pyarray(py)
    }
    /// The interpolation weights, one row per point: (nodes, weights), each (m, width^dim);
    /// a stencil node off the lattice has weight 0 (and node 0).
    fn stencils<'py>(&self, py: Python<'py>) -> PyResult<Stencils<'py>> {
        let (m, size) = (self.inner.num_points(), self.inner.stencil_size());
        let (nodes, weights) = py.detach(|| self.inner.stencils());
        let nodes = nodes.into_iter().map(|i| i as i64).collect::<Vec<_>>().into_pyarray(py).reshape([m, size])?;
        Ok((nodes, matrix(py, weights, m, size)?))
    }
    /// Lattice values u (num_nodes, k) at the points: (m, k), written into `out` when given.
    #[pyo3(signature = (u, threads = None, out = None))]
    fn interpolate<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray2<'py, f64>,
        threads: Option<usize>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.interp(py, &u, threads, out)
    }
    /// Point values f (m, k) to a lattice density (num_nodes, k), written into `out` when given.
    #[pyo3(signature = (f, threads = None, out = None))]
    fn spread<'py>(
        &self,
        py: Python<'py>,
        f: PyReadonlyArray2<'py, f64>,
        threads: Option<usize>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.spread_(py, &f, threads, out)
    }
}

/// Interpolates the lattice field u (num_nodes, k) to the points (m, d): (m, k).
#[pyfunction]
#[pyo3(signature = (grid, kernel, u, points, threads = None))]
fn interpolate<'py>(
    py: Python<'py>,
    grid: &PyGrid,
    kernel: &str,
    u: PyReadonlyArray2<'py, f64>,
    points: PyReadonlyArray2<'py, f64>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let plan = PyPlan { inner: PyPlan::build(py, &grid.inner, kernel, &points, threads)? };
    plan.interp(py, &u, threads, None)
}

/// Spreads the point values f (m, k) at the points (m, d) to a lattice density (num_nodes, k).
#[pyfunction]
#[pyo3(signature = (grid, kernel, f, points, threads = None))]
fn spread<'py>(
    py: Python<'py>,
    grid: &PyGrid,
    kernel: &str,
    f: PyReadonlyArray2<'py, f64>,
    points: PyReadonlyArray2<'py, f64>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let plan = PyPlan { inner: PyPlan::build(py, &grid.inner, kernel, &points, threads)? };
    plan.spread_(py, &f, threads, None)
}

/// From a back end's velocity DoFs to lattice slots.
#[pyclass(name = "DofMap", module = "afsi._core", frozen)]
struct PyDofMap {
    inner: afsi_core::DofMap,
}

#[pymethods]
impl PyDofMap {
    /// One coordinate (n, d) and one component (n,) per DoF.
    #[staticmethod]
    #[pyo3(signature = (grid, coords, components, ncomp, tol = afsi_core::DEFAULT_LOCATE_TOL))]
    fn from_dofs(
        py: Python<'_>,
        grid: &PyGrid,
        coords: PyReadonlyArray2<'_, f64>,
        components: PyReadonlyArray1<'_, i64>,
        ncomp: usize,
        tol: f64,
    ) -> PyResult<Self> {
        check_points(&grid.inner, &coords)?;
        let c = data(&coords);
        let comps = as_indices(&components, "DoF map: negative component", CoreError::InvalidDofMap)?;
        let inner = py.detach(|| afsi_core::DofMap::from_dofs(&grid.inner, &c, &comps, ncomp, tol)).map_err(err)?;
        Ok(PyDofMap { inner })
    }
    /// DoF node * ncomp + c at node_coords[node].
    #[staticmethod]
    #[pyo3(signature = (grid, node_coords, ncomp, tol = afsi_core::DEFAULT_LOCATE_TOL))]
    fn interleaved(py: Python<'_>, grid: &PyGrid, node_coords: PyReadonlyArray2<'_, f64>, ncomp: usize, tol: f64) -> PyResult<Self> {
        check_points(&grid.inner, &node_coords)?;
        let c = data(&node_coords);
        let inner = py.detach(|| afsi_core::DofMap::interleaved(&grid.inner, &c, ncomp, tol)).map_err(err)?;
        Ok(PyDofMap { inner })
    }
    /// DoF c * nnodes + node at node_coords[node].
    #[staticmethod]
    #[pyo3(signature = (grid, node_coords, ncomp, tol = afsi_core::DEFAULT_LOCATE_TOL))]
    fn blocked(py: Python<'_>, grid: &PyGrid, node_coords: PyReadonlyArray2<'_, f64>, ncomp: usize, tol: f64) -> PyResult<Self> {
        check_points(&grid.inner, &node_coords)?;
        let c = data(&node_coords);
        let inner = py.detach(|| afsi_core::DofMap::blocked(&grid.inner, &c, ncomp, tol)).map_err(err)?;
        Ok(PyDofMap { inner })
    }
    #[getter]
    fn num_dofs(&self) -> usize {
        self.inner.num_dofs()
    }
    #[getter]
    fn ncomp(&self) -> usize {
        self.inner.ncomp()
    }
    #[getter]
    fn is_complete(&self) -> bool {
        self.inner.is_complete()
    }
    /// Lattice slot node * ncomp + c of each DoF.
    fn slots<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        usize_array(py, self.inner.slots())
    }
    /// DoF values (n,) to a lattice array (num_nodes, ncomp); slots without a DoF are 0.
    fn to_lattice<'py>(&self, py: Python<'py>, values: PyReadonlyArray1<'py, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = data(&values);
        let (n, k) = (self.inner.num_nodes(), self.inner.ncomp());
        let out = py
            .detach(|| {
                let mut out = vec![0.0; n * k];
                self.inner.to_lattice(&v, &mut out).map(|_| out)
            })
            .map_err(err)?;
        matrix(py, out, n, k)
    }
    /// A lattice array (num_nodes, ncomp) to DoF values (n,).
    #[pyo3(name = "from_lattice")]
    fn lattice_to_dofs<'py>(&self, py: Python<'py>, lattice: PyReadonlyArray2<'py, f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let l = data(&lattice);
        let out = py
            .detach(|| {
                let mut out = vec![0.0; self.inner.num_dofs()];
                self.inner.from_lattice(&l, &mut out).map(|_| out)
            })
            .map_err(err)?;
        Ok(out.into_pyarray(py))
    }
}

/// Exact structured-grid solver of (alpha M + beta K) x = b (fast diagonalization).
#[pyclass(name = "FastDiag", module = "afsi._core", frozen)]
struct PyFastDiag {
    inner: afsi_core::FastDiag,
    n: usize,
}

fn boundary(name: &str) -> PyResult<afsi_core::Boundary> {
    match name {
        "dirichlet" => Ok(afsi_core::Boundary::Dirichlet),
        "neumann" => Ok(afsi_core::Boundary::Neumann),
        other => Err(err(CoreError::Solver(format!("unknown boundary condition {other:?}; valid: dirichlet, neumann")))),
    }
}

/// `(lower face, upper face)` of each axis as the core's boundary conditions.
fn boundaries(bcs: &[(String, String)]) -> PyResult<Vec<[afsi_core::Boundary; 2]>> {
    bcs.iter().map(|(lo, hi)| Ok([boundary(lo)?, boundary(hi)?])).collect()
}

#[pymethods]
impl PyFastDiag {
    /// `bcs[a] = (lower face, upper face)` of axis a, each "dirichlet" or "neumann".
    #[new]
    fn new(py: Python<'_>, grid: &PyGrid, bcs: Vec<(String, String)>, alpha: f64, beta: f64) -> PyResult<Self> {
        let b = boundaries(&bcs)?;
        let inner = py.detach(|| afsi_core::FastDiag::new(&grid.inner, &b, alpha, beta)).map_err(err)?;
        Ok(PyFastDiag { inner, n: grid.inner.num_nodes() })
    }
    #[getter]
    fn is_singular(&self) -> bool {
        self.inner.is_singular()
    }
    #[getter]
    fn alpha(&self) -> f64 {
        self.inner.alpha()
    }
    #[getter]
    fn beta(&self) -> f64 {
        self.inner.beta()
    }
    #[getter]
    fn banded_axis(&self) -> usize {
        self.inner.banded_axis()
    }
    /// Solves for each row of b (m, num_nodes); Dirichlet entries of x are 0.
    #[pyo3(signature = (b, out = None))]
    fn solve<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = b.shape()[0];
        let bb = data(&b);
        let n = self.n;
        if b.shape()[1] != n {
            return Err(err(CoreError::Shape(format!("b must have shape ({n},) or (m, {n}), got {:?}", b.shape()))));
        }
        into_out(py, out, [m, n], None, |dst, _| self.inner.solve_many(&bb, dst, m))
    }
}

/// One MPI rank's part of a fast-diagonalization solve on a lattice split into slabs along x.
#[pyclass(name = "SlabFastDiag", module = "afsi._core", frozen)]
struct PySlabFastDiag {
    inner: afsi_core::SlabFastDiag,
}

#[pymethods]
impl PySlabFastDiag {
    /// `bcs` as FastDiag's; `planes = (x0, x1)` this rank's lattice planes, `modes = (y0, y1)` its
    /// range of axis 1's unknowns.
    #[new]
    fn new(
        py: Python<'_>,
        grid: &PyGrid,
        bcs: Vec<(String, String)>,
        alpha: f64,
        beta: f64,
        planes: (usize, usize),
        modes: (usize, usize),
    ) -> PyResult<Self> {
        let b = boundaries(&bcs)?;
        let inner = py.detach(|| afsi_core::SlabFastDiag::new(&grid.inner, &b, alpha, beta, planes, modes)).map_err(err)?;
        Ok(PySlabFastDiag { inner })
    }
    #[getter]
    fn is_singular(&self) -> bool {
        self.inner.is_singular()
    }
    #[getter]
    fn free_planes(&self) -> (usize, usize) {
        self.inner.free_planes()
    }
    #[getter]
    fn unknowns_per_axis(&self) -> Vec<usize> {
        self.inner.unknowns_per_axis()
    }
    #[getter]
    fn slab_len(&self) -> usize {
        self.inner.slab_len()
    }
    #[getter]
    fn forward_len(&self) -> usize {
        self.inner.forward_len()
    }
    #[getter]
    fn lines_len(&self) -> usize {
        self.inner.lines_len()
    }

    /// Stage 1: rows b (m, slab_len) to the tensor rows (m, forward_len), into `out` if given.
    #[pyo3(signature = (b, out = None))]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = b.shape()[0];
        let bb = data(&b);
        into_out(py, out, [m, self.inner.forward_len()], None, |dst, _| self.inner.forward(&bb, dst, m))
    }
    /// Stage 3: the banded line solves, rows (m, lines_len) to rows (m, lines_len), into `out` if given.
    #[pyo3(signature = (t, out = None))]
    fn lines<'py>(
        &self,
        py: Python<'py>,
        t: PyReadonlyArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = t.shape()[0];
        let tt = data(&t);
        into_out(py, out, [m, self.inner.lines_len()], None, |dst, _| self.inner.lines(&tt, dst, m))
    }
    /// Stage 5: tensor rows (m, forward_len) to slab rows (m, slab_len), zero on Dirichlet faces;
    /// t (C-contiguous) is overwritten.
    #[pyo3(signature = (t, out = None))]
    fn backward<'py>(
        &self,
        py: Python<'py>,
        mut t: numpy::PyReadwriteArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = t.shape()[0];
        let tt = t.as_slice_mut().map_err(|_| err(CoreError::Shape("slab fast diagonalization: t must be C-contiguous".into())))?;
        into_out(py, out, [m, self.inner.slab_len()], None, |dst, _| self.inner.backward(tt, dst, m))
    }
}

/// A Kronecker product of banded 1D operators acting on C-order lattice tensors.
#[pyclass(name = "Kron", module = "afsi._core", frozen)]
struct PyKron {
    inner: afsi_core::Kron,
}

#[pymethods]
impl PyKron {
    /// `factors[a] = (rows, cols, indptr, indices, data)`: the CSR arrays of axis a's 1D operator.
    #[new]
    #[allow(clippy::type_complexity)]
    fn new(factors: Vec<(usize, usize, PyReadonlyArray1<'_, i64>, PyReadonlyArray1<'_, i64>, PyReadonlyArray1<'_, f64>)>) -> PyResult<Self> {
        let bands = factors
            .iter()
            .map(|(r, c, p, i, v)| {
                afsi_core::Banded::from_csr(
                    *r,
                    *c,
                    &as_indices(p, "indptr: negative entry", CoreError::Shape)?,
                    &as_indices(i, "indices: negative entry", CoreError::Shape)?,
                    &data(v),
                )
                .map_err(err)
            })
            .collect::<PyResult<Vec<_>>>()?;
        Ok(PyKron { inner: afsi_core::Kron::new(bands).map_err(err)? })
    }
    #[getter]
    fn input_len(&self) -> usize {
        self.inner.input_len()
    }
    #[getter]
    fn output_len(&self) -> usize {
        self.inner.output_len()
    }
    /// Applies the product to each row of x (m, input_len).
    #[pyo3(signature = (x, out = None))]
    fn apply<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (m, nin, nout) = (x.shape()[0], self.inner.input_len(), self.inner.output_len());
        if x.shape()[1] != nin {
            return Err(err(CoreError::Shape(format!("x must have shape ({nin},) or (m, {nin}), got {:?}", x.shape()))));
        }
        let xx = data(&x);
        into_out(py, out, [m, nout], None, |dst, _| {
            // Row by row with explicit ranges: either length may be zero.
            for r in 0..m {
                self.inner.apply(&xx[r * nin..(r + 1) * nin], &mut dst[r * nout..(r + 1) * nout])?;
            }
            Ok(())
        })
    }
}

/// The convection load ((w . grad) u_c, v_i) of lattice fields w (dim, n) and u (nc, n): (nc, n);
/// with `skew`, its skew-symmetric form 1/2 [((w . grad) u_c, v_i) - ((w . grad) v_i, u_c)].
#[pyfunction]
#[pyo3(signature = (grid, w, u, out = None, skew = false, cell = None))]
#[allow(clippy::too_many_arguments)]
fn convection<'py>(
    py: Python<'py>,
    grid: &PyGrid,
    w: PyReadonlyArray2<'py, f64>,
    u: PyReadonlyArray2<'py, f64>,
    out: Option<Bound<'py, PyArray2<f64>>>,
    skew: bool,
    cell: Option<Vec<f64>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (wd, ud) = (data(&w), data(&u));
    let nc = u.shape()[0];
    let n = grid.inner.num_nodes();
    if w.shape() != [grid.inner.dim(), n] || u.shape()[1] != n {
        return Err(err(CoreError::Shape(format!(
            "w must have shape ({}, {n}) and u (nc, {n}); got {:?} and {:?}",
            grid.inner.dim(),
            w.shape(),
            u.shape()
        ))));
    }
    if let Some(h) = cell {
        return into_out(py, out, [nc, n], None, |dst, _| afsi_core::convection_with_cells(&grid.inner, &h, &wd, &ud, nc, dst, skew));
    }
    let form = if skew { afsi_core::skew_convection } else { afsi_core::convection };
    into_out(py, out, [nc, n], None, |dst, _| form(&grid.inner, &wd, &ud, nc, dst))
}

/// The points (m, d) with those at most `tolerance` lattice spacings outside the box moved onto
/// its walls: a new array. Any point still outside is an OutsideBoxError naming the first one.
#[pyfunction]
#[pyo3(signature = (grid, points, tolerance = 0.0))]
fn clip_to_box<'py>(py: Python<'py>, grid: &PyGrid, points: PyReadonlyArray2<'py, f64>, tolerance: f64) -> PyResult<Bound<'py, PyArray2<f64>>> {
    check_points(&grid.inner, &points)?;
    let mut x = data(&points).into_owned();
    let m = py.detach(|| grid.inner.clip_to_box(&mut x, tolerance)).map_err(err)?;
    matrix(py, x, m, grid.inner.dim())
}

// -- the solid's element loop -----------------------------------------------------------------

/// The solid's element loop (afsi_core::SolidAssembly): connectivity (nel, nloc), scalar basis
/// gradients at the quadrature points (nel, nq, nloc, dim) and weights (nel, nq).
#[pyclass(name = "SolidAssembly", module = "afsi._core", frozen)]
struct PySolidAssembly {
    inner: afsi_core::SolidAssembly,
}

fn usize_array<'py>(py: Python<'py>, v: &[usize]) -> Bound<'py, PyArray1<i64>> {
    v.iter().map(|&x| x as i64).collect::<Vec<_>>().into_pyarray(py)
}

/// (element, point, det F, number of inverted elements) of the first inverted point.
type InvertedTuple = (usize, usize, f64, usize);
/// F (nel, nq, d, d), Jbar (nel,) and the first inverted point, if any.
type Kinematics<'py> = (Bound<'py, PyArrayDyn<f64>>, Bound<'py, PyArray1<f64>>, Option<InvertedTuple>);

impl PySolidAssembly {
    fn dilatation<'a>(
        &self,
        f: &'a Option<Cow<'a, [f64]>>,
        du: &'a Option<Cow<'a, [f64]>>,
        d2u: &'a [f64],
    ) -> PyResult<Option<afsi_core::Dilatation<'a>>> {
        match (f, du) {
            (Some(f), Some(du)) => Ok(Some(afsi_core::Dilatation { f, du, d2u })),
            (None, None) => Ok(None),
            _ => Err(bad_argument("the mean-dilatation terms need both F and dU".into())),
        }
    }
}

/// A solid's element node numbers as indices.
fn node_numbers(elements: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<usize>> {
    as_indices(elements, "solid: negative node number", CoreError::Shape)
}

#[pymethods]
impl PySolidAssembly {
    #[new]
    fn new(
        py: Python<'_>,
        dim: usize,
        num_nodes: usize,
        elements: PyReadonlyArray2<'_, i64>,
        grads: PyReadonlyArrayDyn<'_, f64>,
        dx: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Self> {
        let (nel, nloc) = (elements.shape()[0], elements.shape()[1]);
        if dx.shape()[0] != nel || grads.ndim() != 4 || grads.shape()[..3] != [nel, dx.shape()[1], nloc] {
            return Err(err(CoreError::Shape(format!(
                "solid: elements (nel, nloc), grads (nel, nq, nloc, dim) and dx (nel, nq) do not agree: {:?}, {:?}, {:?}",
                elements.shape(),
                grads.shape(),
                dx.shape()
            ))));
        }
        let el = node_numbers(&elements)?;
        let (g, w) = (data(&grads), data(&dx));
        let inner = py.detach(|| afsi_core::SolidAssembly::new(dim, num_nodes, nloc, &el, &g, &w)).map_err(err)?;
        Ok(PySolidAssembly { inner })
    }
    /// Affine elements: the gradients from `reference` (nq, nloc, dim) and `maps` (nel, dim, dim).
    #[staticmethod]
    fn affine(
        py: Python<'_>,
        num_nodes: usize,
        elements: PyReadonlyArray2<'_, i64>,
        reference: PyReadonlyArray3<'_, f64>,
        maps: PyReadonlyArray3<'_, f64>,
        dx: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Self> {
        let (nel, nloc, dim) = (elements.shape()[0], elements.shape()[1], maps.shape()[2]);
        if dx.shape()[0] != nel || reference.shape() != [dx.shape()[1], nloc, dim] || maps.shape() != [nel, dim, dim] {
            return Err(err(CoreError::Shape(format!(
                "solid: elements (nel, nloc), reference (nq, nloc, dim), maps (nel, dim, dim) and dx (nel, nq) do not agree: {:?}, {:?}, {:?}, {:?}",
                elements.shape(),
                reference.shape(),
                maps.shape(),
                dx.shape()
            ))));
        }
        let el = node_numbers(&elements)?;
        let (r, m, w) = (data(&reference), data(&maps), data(&dx));
        let inner = py.detach(|| afsi_core::SolidAssembly::new_affine(dim, num_nodes, nloc, &el, &r, &m, &w)).map_err(err)?;
        Ok(PySolidAssembly { inner })
    }
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    #[getter]
    fn num_nodes(&self) -> usize {
        self.inner.num_nodes()
    }
    #[getter]
    fn num_elements(&self) -> usize {
        self.inner.num_elements()
    }
    #[getter]
    fn nodes_per_element(&self) -> usize {
        self.inner.nodes_per_element()
    }
    #[getter]
    fn num_points(&self) -> usize {
        self.inner.num_points()
    }
    #[getter]
    fn nnz(&self) -> usize {
        self.inner.nnz()
    }
    /// Element volumes (nel,).
    fn volumes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.volumes().to_vec().into_pyarray(py)
    }
    /// The tangent's CSR pattern: (indptr, indices).
    fn pattern<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>) {
        (usize_array(py, self.inner.indptr()), usize_array(py, self.inner.indices()))
    }
    /// F = I + grad u (nel, nq, d, d), Jbar (nel,) and the first inverted point or None.
    #[pyo3(signature = (u, threads = None))]
    fn kinematics<'py>(&self, py: Python<'py>, u: PyReadonlyArray1<'py, f64>, threads: Option<usize>) -> PyResult<Kinematics<'py>> {
        let s = &self.inner;
        let (d, nel, nq) = (s.dim(), s.num_elements(), s.num_points());
        let uu = data(&u);
        let mut f = vec![0.0; nel * nq * d * d];
        let mut jbar = vec![0.0; nel];
        let inv = py.detach(|| on_pool(threads, || s.kinematics(&uu, &mut f, &mut jbar)))?.map_err(err)?;
        let f = f.into_pyarray(py).reshape(vec![nel, nq, d, d])?;
        Ok((f, jbar.into_pyarray(py), inv.map(|i| (i.element, i.point, i.det, i.elements))))
    }
    /// The nodal force (num_nodes * d,) from P (nel, nq, d, d), optionally with the mean
    /// dilatation's U'(Jbar) (nel,) at F.
    #[pyo3(signature = (p, f = None, du = None, threads = None))]
    fn force<'py>(
        &self,
        py: Python<'py>,
        p: PyReadonlyArrayDyn<'py, f64>,
        f: Option<PyReadonlyArrayDyn<'py, f64>>,
        du: Option<PyReadonlyArray1<'py, f64>>,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (pp, ff, dd) = (data(&p), f.as_ref().map(data), du.as_ref().map(data));
        let v = self.dilatation(&ff, &dd, &[])?;
        let mut b = vec![0.0; self.inner.num_nodes() * self.inner.dim()];
        py.detach(|| on_pool(threads, || self.inner.force(&pp, v, &mut b)))?.map_err(err)?;
        Ok(b.into_pyarray(py))
    }
    /// The tangent's CSR data (nnz,) from A (nel, nq, d, d, d, d), optionally with the mean
    /// dilatation's U'(Jbar) and U''(Jbar) (nel,) at F.
    #[pyo3(signature = (a, f = None, du = None, d2u = None, threads = None))]
    #[allow(clippy::too_many_arguments)]
    fn tangent<'py>(
        &self,
        py: Python<'py>,
        a: PyReadonlyArrayDyn<'py, f64>,
        f: Option<PyReadonlyArrayDyn<'py, f64>>,
        du: Option<PyReadonlyArray1<'py, f64>>,
        d2u: Option<PyReadonlyArray1<'py, f64>>,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (aa, ff, dd, dd2) = (data(&a), f.as_ref().map(data), du.as_ref().map(data), d2u.as_ref().map(data));
        if dd.is_some() != dd2.is_some() {
            return Err(bad_argument("the mean-dilatation tangent needs both dU and d2U".into()));
        }
        let v = self.dilatation(&ff, &dd, dd2.as_deref().unwrap_or(&[]))?;
        let mut k = vec![0.0; self.inner.nnz()];
        py.detach(|| on_pool(threads, || self.inner.tangent(&aa, v, &mut k)))?.map_err(err)?;
        Ok(k.into_pyarray(py))
    }
    /// A follower pressure p on this surface assembly: the nodal force (num_nodes * d,) from the
    /// basis values phi (nel, nq, nloc) and reference normals (nel, nq, d) at the points.
    #[pyo3(signature = (u, phi, normals, p, threads = None))]
    fn pressure_force<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray1<'py, f64>,
        phi: PyReadonlyArrayDyn<'py, f64>,
        normals: PyReadonlyArrayDyn<'py, f64>,
        p: f64,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (uu, ph, nn) = (data(&u), data(&phi), data(&normals));
        let mut b = vec![0.0; self.inner.num_nodes() * self.inner.dim()];
        py.detach(|| on_pool(threads, || self.inner.pressure_force(&uu, &ph, &nn, p, &mut b)))?.map_err(err)?;
        Ok(b.into_pyarray(py))
    }
    /// The follower pressure's tangent: CSR data (nnz,) on this assembly's pattern.
    #[pyo3(signature = (u, phi, normals, p, threads = None))]
    fn pressure_tangent<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray1<'py, f64>,
        phi: PyReadonlyArrayDyn<'py, f64>,
        normals: PyReadonlyArrayDyn<'py, f64>,
        p: f64,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (uu, ph, nn) = (data(&u), data(&phi), data(&normals));
        let mut k = vec![0.0; self.inner.nnz()];
        py.detach(|| on_pool(threads, || self.inner.pressure_tangent(&uu, &ph, &nn, p, &mut k)))?.map_err(err)?;
        Ok(k.into_pyarray(py))
    }
}

// -- sparse symmetric direct solves ------------------------------------------------------------

/// A sparse symmetric (indefinite) factorization on a fixed pattern (afsi_core::SymmetricFactor).
#[pyclass(name = "SymmetricFactor", module = "afsi._core")]
struct PySymmetricFactor {
    inner: afsi_core::SymmetricFactor,
}

#[pymethods]
impl PySymmetricFactor {
    #[new]
    fn new(py: Python<'_>, n: usize, indptr: PyReadonlyArray1<'_, i64>, indices: PyReadonlyArray1<'_, i64>) -> PyResult<Self> {
        let (ip, ix) = (
            as_indices(&indptr, "sparse pattern: negative indptr", CoreError::Shape)?,
            as_indices(&indices, "sparse pattern: negative index", CoreError::Shape)?,
        );
        let inner = py.detach(|| afsi_core::SymmetricFactor::new(n, &ip, &ix)).map_err(err)?;
        Ok(PySymmetricFactor { inner })
    }
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }
    #[getter]
    fn factor_nnz(&self) -> usize {
        self.inner.factor_nnz()
    }
    #[getter]
    fn negative_eigenvalues(&self) -> usize {
        self.inner.negative_eigenvalues()
    }
    fn factorize(&mut self, py: Python<'_>, values: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        let d = data(&values);
        let inner = &mut self.inner;
        py.detach(|| inner.factorize(&d)).map_err(err)
    }
    /// Solves for `b` of shape (k, n) (k right-hand sides, one per row); returns x like b.
    fn solve<'py>(&self, py: Python<'py>, b: PyReadonlyArray2<'py, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (k, n) = (b.shape()[0], b.shape()[1]);
        let mut x = data(&b).into_owned();
        let inner = &self.inner;
        py.detach(|| inner.solve_in_place(&mut x, k)).map_err(err)?;
        matrix(py, x, k, n)
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("CoreError", py.get_type::<exc::CoreError>())?;
    m.add("GridError", py.get_type::<exc::GridError>())?;
    m.add("DofMapError", py.get_type::<exc::DofMapError>())?;
    m.add("OutsideBoxError", py.get_type::<exc::OutsideBoxError>())?;
    m.add("KernelError", py.get_type::<exc::KernelError>())?;
    m.add("ShapeError", py.get_type::<exc::ShapeError>())?;
    m.add("SolverError", py.get_type::<exc::SolverError>())?;
    m.add_class::<PyGrid>()?;
    m.add_class::<PyPlan>()?;
    m.add_class::<PyDofMap>()?;
    m.add_class::<PyFastDiag>()?;
    m.add_class::<PySlabFastDiag>()?;
    m.add_class::<PyKron>()?;
    m.add_class::<PySolidAssembly>()?;
    m.add_class::<PySymmetricFactor>()?;
    m.add_function(wrap_pyfunction!(delta, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_width, m)?)?;
    m.add_function(wrap_pyfunction!(combine, m)?)?;
    m.add_function(wrap_pyfunction!(max_abs, m)?)?;
    m.add_function(wrap_pyfunction!(transpose, m)?)?;
    m.add_function(wrap_pyfunction!(pointwise, m)?)?;
    m.add_function(wrap_pyfunction!(interpolate, m)?)?;
    m.add_function(wrap_pyfunction!(spread, m)?)?;
    m.add_function(wrap_pyfunction!(convection, m)?)?;
    m.add_function(wrap_pyfunction!(clip_to_box, m)?)?;
    m.add("KERNELS", Kernel::NAMES.to_vec())?;
    m.add("DEFAULT_LOCATE_TOL", afsi_core::DEFAULT_LOCATE_TOL)?;
    Ok(())
}
