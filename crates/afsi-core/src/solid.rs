//! The solid's element loop: kinematics, nodal forces and the tangent of a Lagrangian
//! finite-element solid, on flat arrays.
//!
//! A [`SolidAssembly`] holds a mesh as the back end describes it: the element connectivity
//! (`nel x nloc` node numbers, any Lagrange element of any order), the gradients of the scalar
//! basis functions with respect to the reference coordinates at the quadrature points
//! (`nel x nq x nloc x dim`) and the quadrature weights times the Jacobian (`nel x nq`). The vector
//! DoFs are node-major: DoF `dim * node + i` is component `i` of the node's displacement.
//!
//! * [`SolidAssembly::kinematics`]: `F = I + grad u` at every quadrature point, the element-mean
//!   Jacobians `Jbar_e = int_e det F dX / V_e`, and the first inverted point (`det F <= 0` or not
//!   finite), if any;
//! * [`SolidAssembly::force`]: `b_(a,i) = -sum_e sum_q (P + U'(Jbar_e) cof F)_iJ dphi_a,J dx` from
//!   the first Piola-Kirchhoff stress `P` at the points (evaluated by the caller: materials are
//!   strain energies compiled elsewhere) and, optionally, the derivative `U'(Jbar_e)` of a
//!   volumetric penalty per element (Nagtegaal's mean dilatation: the energy `sum_e V_e U(Jbar_e)`,
//!   whose force is the extra stress `U'(Jbar_e) cof F` since `d det F / dF = cof F = J F^-T`);
//! * [`SolidAssembly::tangent`]: `K = -db/du` into the data of a CSR matrix whose pattern
//!   ([`SolidAssembly::indptr`], [`SolidAssembly::indices`], sorted column indices) is computed
//!   once, at construction, from the connectivity: `K_(a i, b k) = sum_q A_iJkL dphi_a,J dphi_b,L dx`
//!   and, with the penalty, `U'(Jbar_e) d cof F / dF` in place of `A`'s share plus the rank-one
//!   term `U''(Jbar_e) / V_e g_(a,i) g_(b,k)` of `g = int_e cof F grad phi dX`;
//! * [`SolidAssembly::pressure_force`], [`SolidAssembly::pressure_tangent`]: a follower pressure
//!   on a surface, with the surface's faces as the elements (their elements' nodes and basis
//!   gradients at the faces' quadrature points), the basis values and reference normals there.
//!
//! # Parallelism and determinism
//!
//! Per-element work (F, local forces) is parallel over elements, each writing its own slots. The
//! force's sum over elements is a gather: each node adds its contributions itself, element by
//! element in increasing element order. The tangent's element matrices are computed element by
//! element (each element's `A` read once) and added into the CSR data colour by colour: the
//! elements are coloured once, at construction (greedy, in element order), so that no two of a
//! colour share a node; the elements of one colour run in parallel and write disjoint rows. (The
//! surface terms gather row blocks node by node, like the force.) Every output value is thus
//! accumulated in one fixed order whatever the number of threads: results are bitwise identical
//! for any thread count, with no atomics or locks.

use crate::error::CoreError;
use rayon::prelude::*;

/// The first inverted quadrature point found by [`SolidAssembly::kinematics`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inverted {
    /// The lowest-numbered element with a point where `det F <= 0` or is not finite.
    pub element: usize,
    /// Its first such quadrature point.
    pub point: usize,
    /// `det F` there.
    pub det: f64,
    /// How many elements have such a point.
    pub elements: usize,
}

/// The mean-dilatation penalty's derivatives per element, with the deformation gradient they
/// were evaluated at (as [`SolidAssembly::kinematics`] returned it).
#[derive(Debug, Clone, Copy)]
pub struct Dilatation<'a> {
    /// `F` at the points, `nel * nq * dim * dim`.
    pub f: &'a [f64],
    /// `U'(Jbar_e)`, `nel`.
    pub du: &'a [f64],
    /// `U''(Jbar_e)`, `nel` (read by the tangent only; the force accepts an empty slice).
    pub d2u: &'a [f64],
}

/// A solid mesh's element loop: connectivity, basis gradients and weights, the CSR pattern of
/// its tangent. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct SolidAssembly {
    dim: usize,
    num_nodes: usize,
    nloc: usize,
    nel: usize,
    nq: usize,
    /// `nel * nloc` node numbers.
    elements: Vec<usize>,
    /// The scalar basis gradients at the quadrature points.
    grads: Gradients,
    /// `nel * nq`.
    dx: Vec<f64>,
    /// Element volumes, `nel`.
    volumes: Vec<f64>,
    /// The incidences of node n, `elem * nloc + a` in increasing element order, are
    /// `inc[inc_ptr[n]..inc_ptr[n + 1]]`.
    inc_ptr: Vec<usize>,
    inc: Vec<usize>,
    /// For incidence `t` and local node `b`, the rank of node `elements[e * nloc + b]` among the
    /// neighbours of the incident node: `inc_cols[t * nloc + b]`.
    inc_cols: Vec<u32>,
    /// The incidence of local node `a` of element `e`: `elem_inc[e * nloc + a]`.
    elem_inc: Vec<usize>,
    /// Elements by colour (no two elements of one colour share a node), in increasing order
    /// within each: `colour_elems[colour_ptr[c]..colour_ptr[c + 1]]`.
    colour_ptr: Vec<usize>,
    colour_elems: Vec<usize>,
    /// Node n has `nb_ptr[n + 1] - nb_ptr[n]` neighbours (nodes it shares an element with,
    /// itself included); its rows have `dim` entries per neighbour.
    nb_ptr: Vec<usize>,
    indptr: Vec<usize>,
    indices: Vec<usize>,
}

/// The basis gradients at the quadrature points: stored, or on affine elements formed from the
/// reference gradients and each element's map, which reads far less memory per evaluation.
#[derive(Debug, Clone)]
enum Gradients {
    /// `nel * nq * nloc * dim` (element, point, local node, axis).
    Stored(Vec<f64>),
    /// `reference`: `nq * nloc * dim` (point, local node, reference axis); `maps`: `nel * dim *
    /// dim`, row-major `T_e`; the gradient is `g_(e,q,a,j) = sum_k reference_(q,a,k) T_(e,k,j)`.
    Affine { reference: Vec<f64>, maps: Vec<f64> },
}

/// Room for one point's gradients, `nloc * dim` values, when they are formed (affine elements).
const GRAD_ROOM: usize = 96;

/// A raw pointer that may cross threads: the tangent's data, written by the elements of one
/// colour at a time (see the SAFETY note where it is written through).
#[derive(Clone, Copy)]
struct SyncPtr(*mut f64);
// SAFETY: it points into a buffer borrowed mutably for the whole parallel region, and the tasks
// that share it write disjoint entries (the rows of the nodes of distinct elements of one colour).
unsafe impl Send for SyncPtr {}
// SAFETY: as for Send: shared references only copy the pointer out (`get`).
unsafe impl Sync for SyncPtr {}
impl SyncPtr {
    #[inline(always)]
    fn get(self) -> *mut f64 {
        self.0
    }
}

/// `cof F = det F F^-T` of a `D x D` matrix (row-major) and `det F`.
#[inline(always)]
fn cofactor<const D: usize>(f: &[f64]) -> ([f64; 9], f64) {
    let mut c = [0.0; 9];
    if D == 2 {
        c[0] = f[3];
        c[1] = -f[2];
        c[2] = -f[1];
        c[3] = f[0];
        (c, f[0] * f[3] - f[1] * f[2])
    } else {
        for i in 0..3 {
            let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
            for j in 0..3 {
                let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
                c[i * 3 + j] = f[i1 * 3 + j1] * f[i2 * 3 + j2] - f[i1 * 3 + j2] * f[i2 * 3 + j1];
            }
        }
        (c, f[0] * c[0] + f[1] * c[1] + f[2] * c[2])
    }
}

/// `det F` of a `D x D` matrix (row-major).
#[inline(always)]
fn det<const D: usize>(f: &[f64]) -> f64 {
    if D == 2 {
        f[0] * f[3] - f[1] * f[2]
    } else {
        f[0] * (f[4] * f[8] - f[5] * f[7]) - f[1] * (f[3] * f[8] - f[5] * f[6]) + f[2] * (f[3] * f[7] - f[4] * f[6])
    }
}

fn check_len(what: &str, got: usize, want: usize) -> Result<(), CoreError> {
    if got != want {
        return Err(CoreError::Shape(format!("{what} must have {want} values, got {got}")));
    }
    Ok(())
}

impl SolidAssembly {
    /// A solid of `num_nodes` nodes in dimension `dim` (2 or 3): `elements` the `nel * nloc` node
    /// numbers of the elements (row-major), `grads` the scalar basis gradients at the quadrature
    /// points, `nel * nq * nloc * dim` (element, point, local node, axis), `dx` the quadrature
    /// weights `nel * nq`. Computes the tangent's CSR pattern.
    pub fn new(dim: usize, num_nodes: usize, nloc: usize, elements: &[usize], grads: &[f64], dx: &[f64]) -> Result<Self, CoreError> {
        if dim != 2 && dim != 3 {
            return Err(CoreError::Shape(format!("solid: dimension must be 2 or 3, got {dim}")));
        }
        if nloc == 0 {
            return Err(CoreError::Shape("solid: elements must have at least one node".into()));
        }
        if elements.len() % nloc != 0 {
            return Err(CoreError::Shape(format!("solid: {} element node numbers is not a multiple of {nloc} nodes per element", elements.len())));
        }
        let nel = elements.len() / nloc;
        if nel == 0 {
            return Err(CoreError::Shape("solid: the mesh has no elements".into()));
        }
        if dx.len() % nel != 0 {
            return Err(CoreError::Shape(format!("solid: {} quadrature weights is not a multiple of {nel} elements", dx.len())));
        }
        let nq = dx.len() / nel;
        if nq == 0 {
            return Err(CoreError::Shape("solid: the elements have no quadrature points".into()));
        }
        check_len("solid: grads (nel * nq * nloc * dim)", grads.len(), nel * nq * nloc * dim)?;
        if let Some(t) = elements.iter().position(|&n| n >= num_nodes) {
            return Err(CoreError::Shape(format!("solid: element {} has node {}, but the mesh has {num_nodes} nodes", t / nloc, elements[t])));
        }
        let volumes: Vec<f64> = dx.chunks_exact(nq).map(|w| w.iter().sum()).collect();
        // Incidences by node: a stable counting sort keeps them in increasing element order.
        let mut inc_ptr = vec![0usize; num_nodes + 1];
        for &n in elements {
            inc_ptr[n + 1] += 1;
        }
        for n in 0..num_nodes {
            inc_ptr[n + 1] += inc_ptr[n];
        }
        let mut inc = vec![0usize; elements.len()];
        let mut next = inc_ptr.clone();
        for (t, &n) in elements.iter().enumerate() {
            inc[next[n]] = t;
            next[n] += 1;
        }
        // Neighbours of each node, sorted, and the rank of every element node among them.
        let per_node: Vec<(Vec<usize>, Vec<u32>)> = (0..num_nodes)
            .into_par_iter()
            .map(|n| {
                let mine = &inc[inc_ptr[n]..inc_ptr[n + 1]];
                let mut nb: Vec<usize> = mine.iter().flat_map(|&t| elements[(t / nloc) * nloc..(t / nloc + 1) * nloc].iter().copied()).collect();
                nb.sort_unstable();
                nb.dedup();
                let ranks = mine
                    .iter()
                    .flat_map(|&t| elements[(t / nloc) * nloc..(t / nloc + 1) * nloc].iter().map(|m| nb.binary_search(m).unwrap_or(0) as u32))
                    .collect();
                (nb, ranks)
            })
            .collect();
        let mut nb_ptr = Vec::with_capacity(num_nodes + 1);
        nb_ptr.push(0);
        let mut nbrs = Vec::new();
        let mut inc_cols = Vec::with_capacity(elements.len() * nloc);
        for (nb, ranks) in &per_node {
            nbrs.extend_from_slice(nb);
            nb_ptr.push(nbrs.len());
            inc_cols.extend_from_slice(ranks);
        }
        drop(per_node);
        let mut indptr = Vec::with_capacity(num_nodes * dim + 1);
        indptr.push(0);
        let mut indices = Vec::with_capacity(nbrs.len() * dim * dim);
        for n in 0..num_nodes {
            let nb = &nbrs[nb_ptr[n]..nb_ptr[n + 1]];
            for _ in 0..dim {
                for &m in nb {
                    indices.extend((0..dim).map(|k| dim * m + k));
                }
                indptr.push(indices.len());
            }
        }
        let mut elem_inc = vec![0usize; elements.len()];
        for (t, &s) in inc.iter().enumerate() {
            elem_inc[s] = t;
        }
        // Greedy colouring in element order: the first colour no earlier neighbour has.
        let mut colour = vec![usize::MAX; nel];
        let mut stamp: Vec<usize> = Vec::new();
        for e in 0..nel {
            for &n in &elements[e * nloc..(e + 1) * nloc] {
                for &t in &inc[inc_ptr[n]..inc_ptr[n + 1]] {
                    let c = colour[t / nloc];
                    if c != usize::MAX {
                        stamp[c] = e;
                    }
                }
            }
            let c = stamp.iter().position(|&st| st != e).unwrap_or(stamp.len());
            if c == stamp.len() {
                stamp.push(e);
            }
            colour[e] = c;
        }
        let mut colour_ptr = vec![0usize; stamp.len() + 1];
        for &c in &colour {
            colour_ptr[c + 1] += 1;
        }
        for c in 0..stamp.len() {
            colour_ptr[c + 1] += colour_ptr[c];
        }
        let mut colour_elems = vec![0usize; nel];
        let mut next = colour_ptr.clone();
        for (e, &c) in colour.iter().enumerate() {
            colour_elems[next[c]] = e;
            next[c] += 1;
        }
        Ok(SolidAssembly {
            dim,
            num_nodes,
            nloc,
            nel,
            nq,
            elements: elements.to_vec(),
            grads: Gradients::Stored(grads.to_vec()),
            dx: dx.to_vec(),
            volumes,
            inc_ptr,
            inc,
            inc_cols,
            elem_inc,
            colour_ptr,
            colour_elems,
            nb_ptr,
            indptr,
            indices,
        })
    }

    /// [`SolidAssembly::new`] for affine elements (simplices): the gradients from `reference`,
    /// `nq * nloc * dim` (the reference basis gradients at the points), and `maps`, `nel * dim *
    /// dim` (each element's `T_e`, row-major, the inverse of its Jacobian): `g_(e,q,a,j) = sum_k
    /// reference_(q,a,k) T_(e,k,j)`, formed where used instead of stored.
    pub fn new_affine(
        dim: usize,
        num_nodes: usize,
        nloc: usize,
        elements: &[usize],
        reference: &[f64],
        maps: &[f64],
        dx: &[f64],
    ) -> Result<Self, CoreError> {
        if nloc * dim > GRAD_ROOM {
            return Err(CoreError::Shape(format!("solid: {nloc} nodes of dimension {dim} is more than the affine gradients have room for")));
        }
        let nel = elements.len().checked_div(nloc).unwrap_or(0);
        let nq = dx.len().checked_div(nel).unwrap_or(0);
        check_len("solid: reference gradients (nq * nloc * dim)", reference.len(), nq * nloc * dim)?;
        check_len("solid: element maps (nel * dim * dim)", maps.len(), nel * dim * dim)?;
        // The checks and the pattern as for stored gradients (whose values the pattern does not
        // need), then the gradients kept as reference and maps.
        let mut s = SolidAssembly::new(dim, num_nodes, nloc, elements, &vec![0.0; nel * nq * nloc * dim], dx)?;
        s.grads = Gradients::Affine { reference: reference.to_vec(), maps: maps.to_vec() };
        Ok(s)
    }

    /// The dimension (2 or 3).
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// The number of nodes (`dim` DoFs each).
    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }
    /// The number of elements.
    pub fn num_elements(&self) -> usize {
        self.nel
    }
    /// Nodes per element.
    pub fn nodes_per_element(&self) -> usize {
        self.nloc
    }
    /// Quadrature points per element.
    pub fn num_points(&self) -> usize {
        self.nq
    }
    /// Element volumes `V_e = sum_q dx`.
    pub fn volumes(&self) -> &[f64] {
        &self.volumes
    }
    /// CSR row pointers of the tangent, `num_nodes * dim + 1`.
    pub fn indptr(&self) -> &[usize] {
        &self.indptr
    }
    /// CSR column indices of the tangent, sorted within each row.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }
    /// The tangent's number of stored entries.
    pub fn nnz(&self) -> usize {
        self.indices.len()
    }

    /// `F = I + grad u` at the points into `f` (`nel * nq * dim * dim`, row-major `F_iJ`) from the
    /// flat node-major displacement `u` (`num_nodes * dim`), and `Jbar_e = sum_q det F dx / V_e`
    /// into `jbar` (`nel`). Returns the first inverted point, if any (then `f` and `jbar` are
    /// filled all the same).
    pub fn kinematics(&self, u: &[f64], f: &mut [f64], jbar: &mut [f64]) -> Result<Option<Inverted>, CoreError> {
        let d = self.dim;
        check_len("solid: u (num_nodes * dim)", u.len(), self.num_nodes * d)?;
        check_len("solid: F (nel * nq * dim * dim)", f.len(), self.nel * self.nq * d * d)?;
        check_len("solid: Jbar (nel)", jbar.len(), self.nel)?;
        let mut first = vec![(u32::MAX, 0.0); self.nel];
        if d == 2 {
            self.kinematics_impl::<2>(u, f, jbar, &mut first);
        } else {
            self.kinematics_impl::<3>(u, f, jbar, &mut first);
        }
        let mut bad = first.iter().enumerate().filter(|(_, (q, _))| *q != u32::MAX);
        Ok(bad.next().map(|(e, &(q, det))| Inverted { element: e, point: q as usize, det, elements: 1 + bad.count() }))
    }

    /// The gradients at point `eq = e * nq + q`: a slice of the stored ones, or formed in `room`.
    #[inline(always)]
    fn grad<'a, const D: usize>(&'a self, eq: usize, room: &'a mut [f64; GRAD_ROOM]) -> &'a [f64] {
        let m = self.nloc * D;
        match &self.grads {
            Gradients::Stored(g) => &g[eq * m..(eq + 1) * m],
            Gradients::Affine { reference, maps } => {
                let (e, q) = (eq / self.nq, eq % self.nq);
                let r = &reference[q * m..(q + 1) * m];
                let t = &maps[e * D * D..(e + 1) * D * D];
                for a in 0..self.nloc {
                    for j in 0..D {
                        let mut s = 0.0;
                        for k in 0..D {
                            s += r[a * D + k] * t[k * D + j];
                        }
                        room[a * D + j] = s;
                    }
                }
                &room[..m]
            }
        }
    }

    fn kinematics_impl<const D: usize>(&self, u: &[f64], f: &mut [f64], jbar: &mut [f64], first: &mut [(u32, f64)]) {
        let (nloc, nq) = (self.nloc, self.nq);
        f.par_chunks_mut(nq * D * D).zip(jbar.par_iter_mut()).zip(first.par_iter_mut()).enumerate().for_each_init(
            || vec![0.0; nloc * D],
            |un, (e, ((fe, jb), fst))| {
                for (a, &n) in self.elements[e * nloc..(e + 1) * nloc].iter().enumerate() {
                    un[a * D..(a + 1) * D].copy_from_slice(&u[n * D..(n + 1) * D]);
                }
                let mut vol = 0.0;
                let mut room = [0.0; GRAD_ROOM];
                for q in 0..nq {
                    let g = self.grad::<D>(e * nq + q, &mut room);
                    let mut fq = [0.0; 9];
                    for a in 0..nloc {
                        for i in 0..D {
                            let ua = un[a * D + i];
                            for j in 0..D {
                                fq[i * D + j] += ua * g[a * D + j];
                            }
                        }
                    }
                    for i in 0..D {
                        fq[i * D + i] += 1.0;
                    }
                    let j = det::<D>(&fq);
                    if fst.0 == u32::MAX && !(j > 0.0 && j.is_finite()) {
                        *fst = (q as u32, j);
                    }
                    vol += j * self.dx[e * nq + q];
                    fe[q * D * D..(q + 1) * D * D].copy_from_slice(&fq[..D * D]);
                }
                *jb = vol / self.volumes[e];
            },
        );
    }

    /// The nodal force `b` (`num_nodes * dim`, node-major) from the stress `P` at the points
    /// (`nel * nq * dim * dim`, row-major `P_iJ`) and, optionally, the mean-dilatation penalty.
    pub fn force(&self, p: &[f64], dilatation: Option<Dilatation<'_>>, b: &mut [f64]) -> Result<(), CoreError> {
        let d = self.dim;
        check_len("solid: P (nel * nq * dim * dim)", p.len(), self.nel * self.nq * d * d)?;
        check_len("solid: b (num_nodes * dim)", b.len(), self.num_nodes * d)?;
        if let Some(v) = &dilatation {
            check_len("solid: F (nel * nq * dim * dim)", v.f.len(), self.nel * self.nq * d * d)?;
            check_len("solid: U'(Jbar) (nel)", v.du.len(), self.nel)?;
        }
        if d == 2 {
            self.force_impl::<2>(p, dilatation, b);
        } else {
            self.force_impl::<3>(p, dilatation, b);
        }
        Ok(())
    }

    fn force_impl<const D: usize>(&self, p: &[f64], dilatation: Option<Dilatation<'_>>, b: &mut [f64]) {
        let (nloc, nq) = (self.nloc, self.nq);
        // Local forces per element (its own slots), then gathered node by node.
        let mut local = vec![0.0; self.nel * nloc * D];
        local.par_chunks_mut(nloc * D).enumerate().for_each(|(e, le)| {
            for q in 0..nq {
                let eq = e * nq + q;
                let w = self.dx[eq];
                let mut s = [0.0; 9];
                s[..D * D].copy_from_slice(&p[eq * D * D..(eq + 1) * D * D]);
                if let Some(v) = &dilatation {
                    let (c, _) = cofactor::<D>(&v.f[eq * D * D..(eq + 1) * D * D]);
                    for (sv, cv) in s[..D * D].iter_mut().zip(&c[..D * D]) {
                        *sv += v.du[e] * cv;
                    }
                }
                for sv in &mut s[..D * D] {
                    *sv *= w;
                }
                let mut room = [0.0; GRAD_ROOM];
                let g = self.grad::<D>(eq, &mut room);
                for a in 0..nloc {
                    for i in 0..D {
                        let mut acc = 0.0;
                        for j in 0..D {
                            acc += s[i * D + j] * g[a * D + j];
                        }
                        le[a * D + i] -= acc;
                    }
                }
            }
        });
        self.gather::<D>(&local, b);
    }

    /// `b` node by node from local vectors `(element, local node, D)`, in increasing element order.
    fn gather<const D: usize>(&self, local: &[f64], b: &mut [f64]) {
        b.par_chunks_mut(D).enumerate().for_each(|(n, bn)| {
            let mut acc = [0.0; 3];
            for &t in &self.inc[self.inc_ptr[n]..self.inc_ptr[n + 1]] {
                for i in 0..D {
                    acc[i] += local[t * D + i];
                }
            }
            bn.copy_from_slice(&acc[..D]);
        });
    }

    /// The row blocks of the nodes (the `dim` rows of each): disjoint, contiguous slices of `data`.
    fn row_blocks<'a, const D: usize>(&self, data: &'a mut [f64]) -> Vec<&'a mut [f64]> {
        let mut blocks = Vec::with_capacity(self.num_nodes);
        let mut rest = data;
        for n in 0..self.num_nodes {
            let (head, tail) = rest.split_at_mut(self.indptr[(n + 1) * D] - self.indptr[n * D]);
            blocks.push(head);
            rest = tail;
        }
        blocks
    }

    /// Adds the rows `kl` `(i, b, k)` of incidence `t` (its node's `D` rows) to the node's block.
    #[inline]
    fn add_rows<const D: usize>(&self, n: usize, t: usize, kl: &[f64], block: &mut [f64]) {
        let nloc = self.nloc;
        let width = D * (self.nb_ptr[n + 1] - self.nb_ptr[n]);
        let cols = &self.inc_cols[t * nloc..(t + 1) * nloc];
        for i in 0..D {
            let row = &mut block[i * width..(i + 1) * width];
            for (b, &jb) in cols.iter().enumerate() {
                let at = jb as usize * D;
                for k in 0..D {
                    row[at + k] += kl[(i * nloc + b) * D + k];
                }
            }
        }
    }

    /// The tangent `K = -db/du` into `data` (the values of the CSR pattern, [`Self::nnz`]) from
    /// `A_iJkL = dP_iJ/dF_kL` at the points (`nel * nq * dim^4`, row-major) and, optionally, the
    /// mean-dilatation penalty.
    pub fn tangent(&self, a: &[f64], dilatation: Option<Dilatation<'_>>, data: &mut [f64]) -> Result<(), CoreError> {
        let d = self.dim;
        check_len("solid: A (nel * nq * dim^4)", a.len(), self.nel * self.nq * d * d * d * d)?;
        check_len("solid: the tangent's data (nnz)", data.len(), self.nnz())?;
        if let Some(v) = &dilatation {
            check_len("solid: F (nel * nq * dim * dim)", v.f.len(), self.nel * self.nq * d * d)?;
            check_len("solid: U'(Jbar) (nel)", v.du.len(), self.nel)?;
            check_len("solid: U''(Jbar) (nel)", v.d2u.len(), self.nel)?;
        }
        if d == 2 {
            self.tangent_impl::<2>(a, dilatation, data);
        } else {
            self.tangent_impl::<3>(a, dilatation, data);
        }
        Ok(())
    }

    fn tangent_impl<const D: usize>(&self, a: &[f64], dilatation: Option<Dilatation<'_>>, data: &mut [f64]) {
        let (nloc, nq) = (self.nloc, self.nq);
        let d4 = D * D * D * D;
        let m = nloc * D;
        data.fill(0.0);
        let out = SyncPtr(data.as_mut_ptr());
        for elems in self.colour_ptr.windows(2).map(|w| &self.colour_elems[w[0]..w[1]]) {
            elems.par_iter().for_each_init(
                || (vec![0.0; m * m], vec![0.0; m]),
                |(ke, g), &e| {
                    ke.fill(0.0);
                    g.fill(0.0);
                    for q in 0..nq {
                        let eq = e * nq + q;
                        let w = self.dx[eq];
                        let mut room = [0.0; GRAD_ROOM];
                        let gr = self.grad::<D>(eq, &mut room);
                        let aq = &a[eq * d4..(eq + 1) * d4];
                        let cof = dilatation.map(|v| cofactor::<D>(&v.f[eq * D * D..(eq + 1) * D * D]));
                        if let Some((c, _)) = &cof {
                            // g_e = int_e cof F grad phi dX (the rank-one term's vector).
                            for b in 0..nloc {
                                for k in 0..D {
                                    let mut acc = 0.0;
                                    for l in 0..D {
                                        acc += c[k * D + l] * gr[b * D + l];
                                    }
                                    g[b * D + k] += acc * w;
                                }
                            }
                        }
                        for al in 0..nloc {
                            let ga = &gr[al * D..(al + 1) * D];
                            // T[i][k][L] = w sum_J dphi_a,J A_iJkL (+ U' w d cof_iJ/dF_kL dphi_a,J).
                            let mut tt = [0.0; 27];
                            for i in 0..D {
                                for jj in 0..D {
                                    let gj = w * ga[jj];
                                    let row = &aq[(i * D + jj) * D * D..(i * D + jj + 1) * D * D];
                                    for (tv, av) in tt[i * D * D..(i + 1) * D * D].iter_mut().zip(row) {
                                        *tv += gj * av;
                                    }
                                }
                            }
                            if let (Some(v), Some((c, j))) = (&dilatation, &cof) {
                                // d cof_iJ / dF_kL = (cof_iJ cof_kL - cof_kJ cof_iL) / det F.
                                let coef = v.du[e] * w / j;
                                let mut cc = [0.0; 3];
                                for i in 0..D {
                                    for jj in 0..D {
                                        cc[i] += c[i * D + jj] * ga[jj];
                                    }
                                }
                                for i in 0..D {
                                    for k in 0..D {
                                        for l in 0..D {
                                            tt[(i * D + k) * D + l] += coef * (cc[i] * c[k * D + l] - cc[k] * c[i * D + l]);
                                        }
                                    }
                                }
                            }
                            for i in 0..D {
                                let krow = &mut ke[(al * D + i) * m..(al * D + i + 1) * m];
                                for b in 0..nloc {
                                    let gb = &gr[b * D..(b + 1) * D];
                                    for k in 0..D {
                                        let mut acc = 0.0;
                                        for l in 0..D {
                                            acc += tt[(i * D + k) * D + l] * gb[l];
                                        }
                                        krow[b * D + k] += acc;
                                    }
                                }
                            }
                        }
                    }
                    if let Some(v) = &dilatation {
                        let r = v.d2u[e] / self.volumes[e];
                        for (row, &gr_) in g.iter().enumerate() {
                            let gai = r * gr_;
                            for (kv, &gv) in ke[row * m..(row + 1) * m].iter_mut().zip(g.iter()) {
                                *kv += gai * gv;
                            }
                        }
                    }
                    for al in 0..nloc {
                        let n = self.elements[e * nloc + al];
                        let t = self.elem_inc[e * nloc + al];
                        let width = D * (self.nb_ptr[n + 1] - self.nb_ptr[n]);
                        let cols = &self.inc_cols[t * nloc..(t + 1) * nloc];
                        for i in 0..D {
                            let start = self.indptr[D * n] + i * width;
                            let krow = &ke[(al * D + i) * m..(al * D + i + 1) * m];
                            for (b, &jb) in cols.iter().enumerate() {
                                for k in 0..D {
                                    let at = start + jb as usize * D + k;
                                    // SAFETY: `at` < nnz (a slot of node n's rows); the elements
                                    // of one colour share no node, so no two tasks write the rows
                                    // of one node, and `data` is borrowed mutably throughout.
                                    unsafe { *out.get().add(at) += krow[b * D + k] };
                                }
                            }
                        }
                    }
                },
            );
        }
    }

    fn check_surface(&self, u: &[f64], phi: &[f64], normals: &[f64]) -> Result<(), CoreError> {
        let (d, nel, nq) = (self.dim, self.nel, self.nq);
        check_len("solid: u (num_nodes * dim)", u.len(), self.num_nodes * d)?;
        check_len("solid: phi (nel * nq * nloc)", phi.len(), nel * nq * self.nloc)?;
        check_len("solid: normals (nel * nq * dim)", normals.len(), nel * nq * d)
    }

    /// `F` at the points (no inversion check: the volume's kinematics make it).
    fn deformation<const D: usize>(&self, u: &[f64]) -> Vec<f64> {
        let mut f = vec![0.0; self.nel * self.nq * D * D];
        let (mut jbar, mut first) = (vec![0.0; self.nel], vec![(u32::MAX, 0.0); self.nel]);
        self.kinematics_impl::<D>(u, &mut f, &mut jbar, &mut first);
        f
    }

    /// A follower pressure `p` on a surface: this assembly's elements are the surface's faces
    /// (each with the nodes of its element, `grads` the element's basis gradients at the face's
    /// quadrature points, `dx` the face's weights), `phi` the basis values there (`nel * nq *
    /// nloc`) and `normals` the reference unit normals (`nel * nq * dim`). Writes the nodal force
    /// `b_(a,i) = -p sum_q (cof F N)_i phi_a dx` (Nanson: `cof F N dA = n da`) into `b`.
    pub fn pressure_force(&self, u: &[f64], phi: &[f64], normals: &[f64], p: f64, b: &mut [f64]) -> Result<(), CoreError> {
        self.check_surface(u, phi, normals)?;
        check_len("solid: b (num_nodes * dim)", b.len(), self.num_nodes * self.dim)?;
        if self.dim == 2 {
            self.pressure_force_impl::<2>(u, phi, normals, p, b);
        } else {
            self.pressure_force_impl::<3>(u, phi, normals, p, b);
        }
        Ok(())
    }

    fn pressure_force_impl<const D: usize>(&self, u: &[f64], phi: &[f64], normals: &[f64], p: f64, b: &mut [f64]) {
        let (nloc, nq) = (self.nloc, self.nq);
        let f = self.deformation::<D>(u);
        let mut local = vec![0.0; self.nel * nloc * D];
        local.par_chunks_mut(nloc * D).enumerate().for_each(|(e, le)| {
            for q in 0..nq {
                let eq = e * nq + q;
                let (c, _) = cofactor::<D>(&f[eq * D * D..(eq + 1) * D * D]);
                let nn = &normals[eq * D..(eq + 1) * D];
                let mut t = [0.0; 3];
                for i in 0..D {
                    for j in 0..D {
                        t[i] += c[i * D + j] * nn[j];
                    }
                    t[i] *= p * self.dx[eq];
                }
                for a in 0..nloc {
                    let ph = phi[eq * nloc + a];
                    for i in 0..D {
                        le[a * D + i] -= t[i] * ph;
                    }
                }
            }
        });
        self.gather::<D>(&local, b);
    }

    /// The follower pressure's tangent `-db/du` (see [`Self::pressure_force`]) into `data` (this
    /// assembly's pattern): `K_(a i, b k) = p sum_q phi_a dx / det F ((cof F N)_i (cof F grad phi_b)_k
    /// - (cof F N)_k (cof F grad phi_b)_i)`. Unsymmetric.
    pub fn pressure_tangent(&self, u: &[f64], phi: &[f64], normals: &[f64], p: f64, data: &mut [f64]) -> Result<(), CoreError> {
        self.check_surface(u, phi, normals)?;
        check_len("solid: the tangent's data (nnz)", data.len(), self.nnz())?;
        if self.dim == 2 {
            self.pressure_tangent_impl::<2>(u, phi, normals, p, data);
        } else {
            self.pressure_tangent_impl::<3>(u, phi, normals, p, data);
        }
        Ok(())
    }

    fn pressure_tangent_impl<const D: usize>(&self, u: &[f64], phi: &[f64], normals: &[f64], p: f64, data: &mut [f64]) {
        let (nloc, nq) = (self.nloc, self.nq);
        let f = self.deformation::<D>(u);
        self.row_blocks::<D>(data).into_par_iter().enumerate().for_each_init(
            || vec![0.0; D * nloc * D],
            |kl, (n, block)| {
                block.fill(0.0);
                for t in self.inc_ptr[n]..self.inc_ptr[n + 1] {
                    let s = self.inc[t];
                    let (e, al) = (s / nloc, s % nloc);
                    kl.fill(0.0);
                    for q in 0..nq {
                        let eq = e * nq + q;
                        let (c, j) = cofactor::<D>(&f[eq * D * D..(eq + 1) * D * D]);
                        let w = p * phi[eq * nloc + al] * self.dx[eq] / j;
                        let nn = &normals[eq * D..(eq + 1) * D];
                        let mut cn = [0.0; 3];
                        for i in 0..D {
                            for jj in 0..D {
                                cn[i] += c[i * D + jj] * nn[jj];
                            }
                        }
                        let mut room = [0.0; GRAD_ROOM];
                        let gr = self.grad::<D>(eq, &mut room);
                        for b in 0..nloc {
                            let mut cg = [0.0; 3];
                            for i in 0..D {
                                for l in 0..D {
                                    cg[i] += c[i * D + l] * gr[b * D + l];
                                }
                            }
                            for i in 0..D {
                                for k in 0..D {
                                    kl[(i * nloc + b) * D + k] += w * (cn[i] * cg[k] - cn[k] * cg[i]);
                                }
                            }
                        }
                    }
                    self.add_rows::<D>(n, t, kl, block);
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small pseudo-random generator (tests only; no dependency).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((self.0 >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
        }
    }

    /// A random "mesh": `nel` elements of `nloc` distinct nodes among `nn`, random gradients and
    /// positive weights (the assembly is algebra on these; no geometry is needed).
    fn random_solid(dim: usize, nn: usize, nel: usize, nloc: usize, nq: usize, seed: u64) -> (SolidAssembly, Vec<usize>, Vec<f64>, Vec<f64>) {
        let mut r = Lcg(seed);
        let mut elements = Vec::new();
        for _ in 0..nel {
            let mut el: Vec<usize> = Vec::new();
            while el.len() < nloc {
                let n = (((r.next() + 0.5) * nn as f64) as usize).min(nn - 1);
                if !el.contains(&n) {
                    el.push(n);
                }
            }
            elements.extend(el);
        }
        let grads: Vec<f64> = (0..nel * nq * nloc * dim).map(|_| r.next()).collect();
        let dx: Vec<f64> = (0..nel * nq).map(|_| 0.1 + r.next() + 0.5).collect();
        (SolidAssembly::new(dim, nn, nloc, &elements, &grads, &dx).unwrap(), elements, grads, dx)
    }

    fn cof_ref(d: usize, f: &[f64]) -> Vec<f64> {
        // det F F^-T by Cramer's rule with explicit minors.
        let mut c = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                let rows: Vec<usize> = (0..d).filter(|&r| r != i).collect();
                let cols: Vec<usize> = (0..d).filter(|&r| r != j).collect();
                let minor = if d == 2 {
                    f[rows[0] * d + cols[0]]
                } else {
                    f[rows[0] * d + cols[0]] * f[rows[1] * d + cols[1]] - f[rows[0] * d + cols[1]] * f[rows[1] * d + cols[0]]
                };
                c[i * d + j] = if (i + j) % 2 == 0 { minor } else { -minor };
            }
        }
        c
    }

    /// Dense reference: element by element, the formulas of the module docs written out.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        d: usize,
        nn: usize,
        nloc: usize,
        elements: &[usize],
        grads: &[f64],
        dx: &[f64],
        p: &[f64],
        a: &[f64],
        f: &[f64],
        dil: Option<(&[f64], &[f64])>,
    ) -> (Vec<f64>, Vec<f64>) {
        let nel = elements.len() / nloc;
        let nq = dx.len() / nel;
        let n = nn * d;
        let mut b = vec![0.0; n];
        let mut k = vec![0.0; n * n];
        let gr = |e: usize, q: usize, a: usize, j: usize| grads[((e * nq + q) * nloc + a) * d + j];
        for e in 0..nel {
            let vol: f64 = (0..nq).map(|q| dx[e * nq + q]).sum();
            let mut g = vec![0.0; nloc * d];
            for q in 0..nq {
                let eq = e * nq + q;
                let fq = &f[eq * d * d..(eq + 1) * d * d];
                let c = cof_ref(d, fq);
                let jdet: f64 = (0..d).map(|j| fq[j] * c[j]).sum();
                for al in 0..nloc {
                    for i in 0..d {
                        for jj in 0..d {
                            let mut s = p[(eq * d + i) * d + jj];
                            if let Some((du, _)) = dil {
                                s += du[e] * c[i * d + jj];
                                g[al * d + i] += c[i * d + jj] * gr(e, q, al, jj) * dx[eq];
                            }
                            b[elements[e * nloc + al] * d + i] -= s * gr(e, q, al, jj) * dx[eq];
                        }
                    }
                    for bl in 0..nloc {
                        for i in 0..d {
                            for kk in 0..d {
                                let mut acc = 0.0;
                                for jj in 0..d {
                                    for l in 0..d {
                                        let mut av = a[(((eq * d + i) * d + jj) * d + kk) * d + l];
                                        if let Some((du, _)) = dil {
                                            av += du[e] * (c[i * d + jj] * c[kk * d + l] - c[kk * d + jj] * c[i * d + l]) / jdet;
                                        }
                                        acc += av * gr(e, q, al, jj) * gr(e, q, bl, l);
                                    }
                                }
                                let (row, col) = (elements[e * nloc + al] * d + i, elements[e * nloc + bl] * d + kk);
                                k[row * n + col] += acc * dx[eq];
                            }
                        }
                    }
                }
            }
            if let Some((_, d2u)) = dil {
                for al in 0..nloc {
                    for bl in 0..nloc {
                        for i in 0..d {
                            for kk in 0..d {
                                let (row, col) = (elements[e * nloc + al] * d + i, elements[e * nloc + bl] * d + kk);
                                k[row * n + col] += d2u[e] / vol * g[al * d + i] * g[bl * d + kk];
                            }
                        }
                    }
                }
            }
        }
        (b, k)
    }

    fn dense(s: &SolidAssembly, data: &[f64]) -> Vec<f64> {
        let n = s.num_nodes() * s.dim();
        let mut k = vec![0.0; n * n];
        for r in 0..n {
            for t in s.indptr()[r]..s.indptr()[r + 1] {
                k[r * n + s.indices()[t]] += data[t];
            }
        }
        k
    }

    fn close(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
    }

    #[test]
    fn matches_the_dense_reference_2d_and_3d() {
        // Any number of nodes per element (5 and 7: no Lagrange simplex).
        for (d, nloc, nq) in [(2, 3, 1), (2, 6, 3), (2, 7, 2), (3, 4, 1), (3, 10, 4), (3, 5, 2)] {
            let nn = 3 * nloc;
            let (s, elements, grads, dx) = random_solid(d, nn, 5, nloc, nq, 7 + d as u64);
            let mut r = Lcg(99);
            let u: Vec<f64> = (0..nn * d).map(|_| 0.05 * r.next()).collect();
            let mut f = vec![0.0; 5 * nq * d * d];
            let mut jbar = vec![0.0; 5];
            assert_eq!(s.kinematics(&u, &mut f, &mut jbar).unwrap(), None);
            // F against the definition.
            for e in 0..5 {
                for q in 0..nq {
                    for i in 0..d {
                        for j in 0..d {
                            let want: f64 = (i == j) as u8 as f64
                                + (0..nloc).map(|a| u[elements[e * nloc + a] * d + i] * grads[((e * nq + q) * nloc + a) * d + j]).sum::<f64>();
                            assert!((f[((e * nq + q) * d + i) * d + j] - want).abs() < 1e-14);
                        }
                    }
                }
            }
            let p: Vec<f64> = (0..f.len()).map(|_| r.next()).collect();
            let a: Vec<f64> = (0..f.len() * d * d).map(|_| r.next()).collect();
            let du: Vec<f64> = (0..5).map(|_| r.next()).collect();
            let d2u: Vec<f64> = (0..5).map(|_| r.next()).collect();
            for dil in [None, Some((&du[..], &d2u[..]))] {
                let (b_want, k_want) = reference(d, nn, nloc, &elements, &grads, &dx, &p, &a, &f, dil);
                let v = dil.map(|(du, d2u)| Dilatation { f: &f, du, d2u });
                let mut b = vec![0.0; nn * d];
                s.force(&p, v, &mut b).unwrap();
                assert!(close(&b, &b_want) < 1e-13, "force {d}D nloc {nloc}: {}", close(&b, &b_want));
                let mut data = vec![f64::NAN; s.nnz()];
                s.tangent(&a, v, &mut data).unwrap();
                let k = dense(&s, &data);
                assert!(close(&k, &k_want) < 1e-13, "tangent {d}D nloc {nloc}: {}", close(&k, &k_want));
            }
        }
    }

    #[test]
    fn affine_gradients_give_what_the_stored_ones_give() {
        // The gradients formed from reference gradients and element maps, against the same
        // gradients stored: F, Jbar, the force, the tangent and a follower pressure's terms.
        for (d, nloc, nq) in [(2, 6, 3), (3, 10, 4), (3, 4, 1)] {
            let (nel, nn) = (6, 3 * nloc);
            let (_, elements, _, dx) = random_solid(d, nn, nel, nloc, nq, 31 + d as u64);
            let mut r = Lcg(5);
            let reference: Vec<f64> = (0..nq * nloc * d).map(|_| r.next()).collect();
            let maps: Vec<f64> = (0..nel * d * d).map(|t| r.next() + if t % (d + 1) == 0 { 1.0 } else { 0.0 }).collect();
            let mut grads = vec![0.0; nel * nq * nloc * d];
            for e in 0..nel {
                for q in 0..nq {
                    for a in 0..nloc {
                        for j in 0..d {
                            grads[((e * nq + q) * nloc + a) * d + j] =
                                (0..d).map(|k| reference[(q * nloc + a) * d + k] * maps[(e * d + k) * d + j]).sum();
                        }
                    }
                }
            }
            let stored = SolidAssembly::new(d, nn, nloc, &elements, &grads, &dx).unwrap();
            let affine = SolidAssembly::new_affine(d, nn, nloc, &elements, &reference, &maps, &dx).unwrap();
            assert_eq!((affine.indptr(), affine.indices()), (stored.indptr(), stored.indices()));
            let u: Vec<f64> = (0..nn * d).map(|_| 0.05 * r.next()).collect();
            let run = |s: &SolidAssembly| {
                let mut f = vec![0.0; nel * nq * d * d];
                let mut jbar = vec![0.0; nel];
                s.kinematics(&u, &mut f, &mut jbar).unwrap();
                let p: Vec<f64> = (0..f.len()).map(|t| ((t * 7) % 5) as f64 - 2.0).collect();
                let a: Vec<f64> = (0..f.len() * d * d).map(|t| ((t * 3) % 7) as f64 - 3.0).collect();
                let du = vec![0.3; nel];
                let d2u = vec![0.7; nel];
                let v = Some(Dilatation { f: &f, du: &du, d2u: &d2u });
                let mut b = vec![0.0; nn * d];
                s.force(&p, v, &mut b).unwrap();
                let mut k = vec![0.0; s.nnz()];
                s.tangent(&a, v, &mut k).unwrap();
                let phi: Vec<f64> = (0..nel * nq * nloc).map(|t| ((t * 5) % 3) as f64 * 0.25).collect();
                let normals: Vec<f64> = (0..nel * nq * d).map(|t| ((t * 11) % 4) as f64 - 1.5).collect();
                let mut pb = vec![0.0; nn * d];
                s.pressure_force(&u, &phi, &normals, 2.0, &mut pb).unwrap();
                let mut pk = vec![0.0; s.nnz()];
                s.pressure_tangent(&u, &phi, &normals, 2.0, &mut pk).unwrap();
                [f, jbar, b, k, pb, pk]
            };
            for (got, want) in run(&affine).iter().zip(run(&stored).iter()) {
                assert!(close(got, want) < 1e-13, "{d}D nloc {nloc}: {}", close(got, want));
            }
        }
        assert!(SolidAssembly::new_affine(3, 40, 10, &(0..10).collect::<Vec<_>>(), &[0.0; 29], &[0.0; 9], &[1.0]).is_err());
    }

    #[test]
    fn pressure_force_by_definition_and_its_tangent_by_differences() {
        for (d, nloc, nq) in [(2, 3, 2), (3, 6, 3)] {
            let nn = 4 * nloc;
            let (s, elements, grads, dx) = random_solid(d, nn, 6, nloc, nq, 21 + d as u64);
            let mut r = Lcg(8);
            let phi: Vec<f64> = (0..6 * nq * nloc).map(|_| r.next()).collect();
            let normals: Vec<f64> = (0..6 * nq * d).map(|_| r.next()).collect();
            let u: Vec<f64> = (0..nn * d).map(|_| 0.05 * r.next()).collect();
            let p = 1.7;
            let mut b = vec![0.0; nn * d];
            s.pressure_force(&u, &phi, &normals, p, &mut b).unwrap();
            // b_(a,i) = -p sum_q (cof F N)_i phi_a dx, with F by definition.
            let mut want = vec![0.0; nn * d];
            for e in 0..6 {
                for q in 0..nq {
                    let eq = e * nq + q;
                    let mut f = vec![0.0; d * d];
                    for i in 0..d {
                        f[i * d + i] = 1.0;
                        for j in 0..d {
                            for a in 0..nloc {
                                f[i * d + j] += u[elements[e * nloc + a] * d + i] * grads[(eq * nloc + a) * d + j];
                            }
                        }
                    }
                    let c = cof_ref(d, &f);
                    for a in 0..nloc {
                        for i in 0..d {
                            let cn: f64 = (0..d).map(|j| c[i * d + j] * normals[eq * d + j]).sum();
                            want[elements[e * nloc + a] * d + i] -= p * cn * phi[eq * nloc + a] * dx[eq];
                        }
                    }
                }
            }
            assert!(close(&b, &want) < 1e-13);
            let mut data = vec![0.0; s.nnz()];
            s.pressure_tangent(&u, &phi, &normals, p, &mut data).unwrap();
            let k = dense(&s, &data);
            let n = nn * d;
            let h = 1e-6;
            let mut fd = vec![0.0; n * n];
            for col in 0..n {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[col] += h;
                um[col] -= h;
                let (mut bp, mut bm) = (vec![0.0; n], vec![0.0; n]);
                s.pressure_force(&up, &phi, &normals, p, &mut bp).unwrap();
                s.pressure_force(&um, &phi, &normals, p, &mut bm).unwrap();
                for row in 0..n {
                    fd[row * n + col] = -(bp[row] - bm[row]) / (2.0 * h);
                }
            }
            assert!(close(&k, &fd) < 1e-7, "{d}D: {}", close(&k, &fd));
        }
    }

    #[test]
    fn pattern_is_the_element_pattern() {
        let (s, elements, _, _) = random_solid(3, 40, 30, 4, 1, 3);
        let d = 3;
        let mut want = std::collections::BTreeSet::new();
        for el in elements.chunks(4) {
            for &a in el {
                for &b in el {
                    for i in 0..d {
                        for k in 0..d {
                            want.insert((a * d + i, b * d + k));
                        }
                    }
                }
            }
        }
        let mut got = std::collections::BTreeSet::new();
        for r in 0..40 * d {
            let cols = &s.indices()[s.indptr()[r]..s.indptr()[r + 1]];
            assert!(cols.windows(2).all(|w| w[0] < w[1]), "row {r} not sorted");
            got.extend(cols.iter().map(|&c| (r, c)));
        }
        assert_eq!(got, want);
        assert_eq!(s.indptr().len(), 40 * d + 1);
    }

    #[test]
    fn no_two_elements_of_a_colour_share_a_node() {
        let (s, elements, _, _) = random_solid(3, 400, 900, 10, 1, 13);
        assert_eq!(*s.colour_ptr.last().unwrap(), 900);
        let mut seen = std::collections::BTreeSet::new();
        for w in s.colour_ptr.windows(2) {
            let mut owner = vec![usize::MAX; 400];
            for &e in &s.colour_elems[w[0]..w[1]] {
                assert!(seen.insert(e), "element {e} coloured twice");
                for &n in &elements[e * 10..(e + 1) * 10] {
                    assert!(owner[n] == usize::MAX || owner[n] == e, "elements {} and {e} share node {n}", owner[n]);
                    owner[n] = e;
                }
            }
        }
        assert_eq!(seen.len(), 900);
    }

    #[test]
    fn bitwise_identical_for_any_thread_count() {
        let (s, _, _, _) = random_solid(3, 400, 900, 10, 4, 11);
        let mut r = Lcg(5);
        let u: Vec<f64> = (0..400 * 3).map(|_| 0.01 * r.next()).collect();
        let p: Vec<f64> = (0..900 * 4 * 9).map(|_| r.next()).collect();
        let a: Vec<f64> = (0..900 * 4 * 81).map(|_| r.next()).collect();
        let du: Vec<f64> = (0..900).map(|_| r.next()).collect();
        let d2u: Vec<f64> = (0..900).map(|_| r.next()).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut f = vec![0.0; 900 * 4 * 9];
                let mut jbar = vec![0.0; 900];
                s.kinematics(&u, &mut f, &mut jbar).unwrap();
                let v = Some(Dilatation { f: &f, du: &du, d2u: &d2u });
                let mut b = vec![0.0; 1200];
                s.force(&p, v, &mut b).unwrap();
                let mut data = vec![0.0; s.nnz()];
                s.tangent(&a, v, &mut data).unwrap();
                let (phi, normals) = (&a[..900 * 4 * 10], &a[..900 * 4 * 3]);
                let mut bp = vec![0.0; 1200];
                s.pressure_force(&u, phi, normals, 2.0, &mut bp).unwrap();
                let mut kp = vec![0.0; s.nnz()];
                s.pressure_tangent(&u, phi, normals, 2.0, &mut kp).unwrap();
                let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                (bits(&f), bits(&jbar), bits(&b), bits(&data), bits(&bp), bits(&kp))
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn the_first_inverted_point_is_reported() {
        // Two triangles of the unit square, P1: grad phi of the reference configuration.
        let elements = [0, 1, 2, 1, 3, 2];
        let g = [-1.0, -1.0, 1.0, 0.0, 0.0, 1.0];
        let g2 = [0.0, -1.0, 1.0, 1.0, -1.0, 0.0];
        let grads: Vec<f64> = g.iter().chain(&g2).copied().collect();
        let s = SolidAssembly::new(2, 4, 3, &elements, &grads, &[0.5, 0.5]).unwrap();
        let (mut f, mut jbar) = (vec![0.0; 8], vec![0.0; 2]);
        assert_eq!(s.kinematics(&[0.0; 8], &mut f, &mut jbar).unwrap(), None);
        assert_eq!(jbar, [1.0, 1.0]);
        // Node 3 (1, 1) pushed across the diagonal inverts element 1 only.
        let mut u = [0.0; 8];
        u[6] = -1.5;
        u[7] = -1.5;
        let inv = s.kinematics(&u, &mut f, &mut jbar).unwrap().unwrap();
        assert_eq!((inv.element, inv.point, inv.elements), (1, 0, 1));
        assert!(inv.det < 0.0);
        // A NaN displacement is reported too (not finite), from element 0.
        u[0] = f64::NAN;
        let inv = s.kinematics(&u, &mut f, &mut jbar).unwrap().unwrap();
        assert_eq!((inv.element, inv.elements), (0, 2));
    }

    #[test]
    fn bad_input_is_an_error() {
        let g = vec![0.0; 6];
        assert!(matches!(SolidAssembly::new(4, 3, 3, &[0, 1, 2], &g, &[1.0]), Err(CoreError::Shape(_))));
        assert!(matches!(SolidAssembly::new(2, 3, 3, &[0, 1, 5], &g, &[1.0]), Err(CoreError::Shape(m)) if m.contains("node 5")));
        assert!(matches!(SolidAssembly::new(2, 3, 3, &[0, 1], &g, &[1.0]), Err(CoreError::Shape(_))));
        assert!(matches!(SolidAssembly::new(2, 3, 3, &[0, 1, 2], &g[..5], &[1.0]), Err(CoreError::Shape(_))));
        assert!(matches!(SolidAssembly::new(2, 3, 0, &[], &g, &[1.0]), Err(CoreError::Shape(_))));
        let s = SolidAssembly::new(2, 3, 3, &[0, 1, 2], &g, &[1.0]).unwrap();
        let (mut f, mut j) = (vec![0.0; 4], vec![0.0; 1]);
        assert!(s.kinematics(&[0.0; 5], &mut f, &mut j).is_err());
        assert!(s.force(&[0.0; 3], None, &mut [0.0; 6]).is_err());
        let v = Dilatation { f: &f, du: &[], d2u: &[] };
        assert!(s.force(&[0.0; 4], Some(v), &mut [0.0; 6]).is_err());
        assert!(s.tangent(&[0.0; 16], None, &mut [0.0; 3]).is_err());
    }
}
