//! DoF maps: from a finite-element back end's velocity DoFs to lattice slots.
//!
//! A back end reports one coordinate per DoF (and, for vector spaces, the component each DoF
//! carries). The map matches each DoF to its lattice node ([`Grid::locate`]) and so absorbs any
//! DoF ordering (dolfinx renumbers, scikit-fem orders vertex, edge, then interior DoFs) and any
//! vector layout (interleaved `node * ncomp + c` or blocked `c * nnodes + node`). Lattice arrays are
//! node-major with `ncomp` components, `(num_nodes, ncomp)` in C order. A map may cover only part of
//! the lattice (one MPI rank's DoFs); lattice slots without a DoF are left alone by
//! [`DofMap::to_lattice`].

use crate::error::{fmt_point, CoreError};
use crate::grid::Grid;
use rayon::prelude::*;

/// The lattice slot (`node * ncomp + component`) of each DoF of a back-end vector.
#[derive(Debug, Clone, PartialEq)]
pub struct DofMap {
    num_nodes: usize,
    ncomp: usize,
    slot: Vec<usize>,
}

impl DofMap {
    /// From one coordinate (`dim` values, row-major) and one component per DoF.
    pub fn from_dofs(grid: &Grid, coords: &[f64], components: &[usize], ncomp: usize, tol: f64) -> Result<DofMap, CoreError> {
        let d = grid.dim();
        if ncomp == 0 {
            return Err(CoreError::InvalidDofMap("DoF map: ncomp must be at least 1".into()));
        }
        if coords.len() != components.len() * d {
            return Err(CoreError::Shape(format!(
                "DoF map: {} component entries need {} coordinates ({d} per DoF), got {}",
                components.len(),
                components.len() * d,
                coords.len()
            )));
        }
        let nodes = grid.locate(coords, tol)?;
        let nslots = slot_count(grid, ncomp)?;
        let mut owner = filled(nslots, usize::MAX)?;
        let mut slot = Vec::with_capacity(nodes.len());
        for (dof, (&node, &c)) in nodes.iter().zip(components).enumerate() {
            if c >= ncomp {
                return Err(CoreError::InvalidDofMap(format!("DoF map: DoF {dof} has component {c}, but the space has {ncomp} components")));
            }
            let sl = node * ncomp + c;
            if owner[sl] != usize::MAX {
                let other = owner[sl];
                return Err(CoreError::InvalidDofMap(format!(
                    "DoF map: DoFs {other} and {dof} both sit at {} with component {c}",
                    fmt_point(&coords[dof * d..(dof + 1) * d])
                )));
            }
            owner[sl] = dof;
            slot.push(sl);
        }
        Ok(DofMap { num_nodes: grid.num_nodes(), ncomp, slot })
    }

    /// A vector space whose DoFs are interleaved by node: DoF `node * ncomp + c`.
    /// `node_coords` holds one coordinate per node.
    pub fn interleaved(grid: &Grid, node_coords: &[f64], ncomp: usize, tol: f64) -> Result<DofMap, CoreError> {
        Self::from_layout(grid, node_coords, ncomp, tol, |node, c, _| node * ncomp + c)
    }

    /// A vector space whose DoFs are blocked by component: DoF `c * nnodes + node`.
    pub fn blocked(grid: &Grid, node_coords: &[f64], ncomp: usize, tol: f64) -> Result<DofMap, CoreError> {
        Self::from_layout(grid, node_coords, ncomp, tol, |node, c, n| c * n + node)
    }

    /// A vector layout given by `dof(node, component, nnodes)`, a bijection onto 0..nnodes*ncomp.
    fn from_layout(
        grid: &Grid,
        node_coords: &[f64],
        ncomp: usize,
        tol: f64,
        dof: impl Fn(usize, usize, usize) -> usize,
    ) -> Result<DofMap, CoreError> {
        let d = grid.dim();
        Self::check_node_coords(d, node_coords)?;
        let n = node_coords.len() / d;
        slot_count(grid, ncomp)?;
        let ndofs = n
            .checked_mul(ncomp)
            .filter(|m| m.checked_mul(d).is_some())
            .ok_or_else(|| CoreError::InvalidDofMap(format!("DoF map: {n} nodes x {ncomp} components are too many DoFs")))?;
        let mut coords = filled(ndofs * d, 0.0)?;
        let mut comps = filled(ndofs, 0usize)?;
        for (node, x) in node_coords.chunks_exact(d).enumerate() {
            for c in 0..ncomp {
                let i = dof(node, c, n);
                coords[i * d..(i + 1) * d].copy_from_slice(x);
                comps[i] = c;
            }
        }
        Self::from_dofs(grid, &coords, &comps, ncomp, tol)
    }

    fn check_node_coords(d: usize, node_coords: &[f64]) -> Result<(), CoreError> {
        if node_coords.len() % d != 0 {
            return Err(CoreError::Shape(format!("DoF map: node coordinates must have {d} values per node, got {} values", node_coords.len())));
        }
        Ok(())
    }

    /// Number of DoFs.
    pub fn num_dofs(&self) -> usize {
        self.slot.len()
    }
    /// Components per lattice node.
    pub fn ncomp(&self) -> usize {
        self.ncomp
    }
    /// Number of lattice nodes of the grid.
    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }
    /// Lattice slot `node * ncomp + c` of each DoF.
    pub fn slots(&self) -> &[usize] {
        &self.slot
    }
    /// Whether every lattice slot carries a DoF.
    pub fn is_complete(&self) -> bool {
        self.slot.len() == self.num_nodes * self.ncomp
    }

    fn check(&self, dofs: usize, lattice: usize) -> Result<(), CoreError> {
        if dofs != self.slot.len() {
            return Err(CoreError::Shape(format!("DoF map: expected {} DoF values, got {dofs}", self.slot.len())));
        }
        if lattice != self.num_nodes * self.ncomp {
            return Err(CoreError::Shape(format!(
                "DoF map: expected {} lattice values ({} nodes x {} components), got {lattice}",
                self.num_nodes * self.ncomp,
                self.num_nodes,
                self.ncomp
            )));
        }
        Ok(())
    }

    /// Writes DoF values into their lattice slots (other slots are left as they are).
    pub fn to_lattice(&self, dof_values: &[f64], lattice: &mut [f64]) -> Result<(), CoreError> {
        self.check(dof_values.len(), lattice.len())?;
        for (&sl, &v) in self.slot.iter().zip(dof_values) {
            lattice[sl] = v;
        }
        Ok(())
    }

    /// Reads the DoF values from their lattice slots (the transpose of [`DofMap::to_lattice`]).
    pub fn from_lattice(&self, lattice: &[f64], dof_values: &mut [f64]) -> Result<(), CoreError> {
        self.check(dof_values.len(), lattice.len())?;
        dof_values.par_iter_mut().zip(self.slot.par_iter()).for_each(|(v, &sl)| *v = lattice[sl]);
        Ok(())
    }
}

/// The number of lattice slots, `num_nodes * ncomp`, or an error where it overflows.
fn slot_count(grid: &Grid, ncomp: usize) -> Result<usize, CoreError> {
    grid.num_nodes()
        .checked_mul(ncomp)
        .ok_or_else(|| CoreError::InvalidDofMap(format!("DoF map: {ncomp} components per node are too many for {} lattice nodes", grid.num_nodes())))
}

/// `vec![value; len]`, or an error (instead of an abort) where the memory cannot be had.
fn filled<T: Clone>(len: usize, value: T) -> Result<Vec<T>, CoreError> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| CoreError::InvalidDofMap(format!("DoF map: cannot allocate {len} entries")))?;
    v.resize(len, value);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::DEFAULT_LOCATE_TOL as TOL;

    fn grid() -> Grid {
        Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[3, 2], 2).unwrap()
    }

    #[test]
    fn interleaved_blocked_and_shuffled_layouts_agree() {
        let g = grid();
        let x = g.node_coordinates();
        let n = g.num_nodes();
        // A lattice field with distinct values per slot.
        let lattice: Vec<f64> = (0..n * 2).map(|i| i as f64 * 0.5 + 1.0).collect();
        let inter = DofMap::interleaved(&g, &x, 2, TOL).unwrap();
        let block = DofMap::blocked(&g, &x, 2, TOL).unwrap();
        assert!(inter.is_complete() && block.is_complete());
        let mut vi = vec![0.0; n * 2];
        let mut vb = vec![0.0; n * 2];
        inter.from_lattice(&lattice, &mut vi).unwrap();
        block.from_lattice(&lattice, &mut vb).unwrap();
        for node in 0..n {
            for c in 0..2 {
                assert_eq!(vi[node * 2 + c], lattice[node * 2 + c]);
                assert_eq!(vb[c * n + node], lattice[node * 2 + c]);
            }
        }
        // A shuffled ordering (reversed nodes, components swapped) with explicit components.
        let order: Vec<(usize, usize)> = (0..n).rev().flat_map(|node| [(node, 1), (node, 0)]).collect();
        let coords: Vec<f64> = order.iter().flat_map(|&(node, _)| x[node * 2..node * 2 + 2].to_vec()).collect();
        let comps: Vec<usize> = order.iter().map(|&(_, c)| c).collect();
        let shuf = DofMap::from_dofs(&g, &coords, &comps, 2, TOL).unwrap();
        let mut vs = vec![0.0; n * 2];
        shuf.from_lattice(&lattice, &mut vs).unwrap();
        for (dof, &(node, c)) in order.iter().enumerate() {
            assert_eq!(vs[dof], lattice[node * 2 + c]);
        }
        let mut back = vec![0.0; n * 2];
        shuf.to_lattice(&vs, &mut back).unwrap();
        assert_eq!(back, lattice);
    }

    #[test]
    fn partial_maps_leave_other_slots_alone() {
        let g = grid();
        let x = g.node_coordinates();
        let half = &x[..(g.num_nodes() / 2) * 2];
        let map = DofMap::interleaved(&g, half, 1, TOL).unwrap();
        assert!(!map.is_complete());
        let mut lattice = vec![-1.0; g.num_nodes()];
        map.to_lattice(&vec![3.0; map.num_dofs()], &mut lattice).unwrap();
        assert!(lattice[..map.num_dofs()].iter().all(|&v| v == 3.0));
        assert!(lattice[map.num_dofs()..].iter().all(|&v| v == -1.0));
    }

    #[test]
    fn inconsistent_maps_are_errors_naming_the_dofs() {
        let g = grid();
        let m = DofMap::from_dofs(&g, &[0.0, 0.0, 1.0, 0.5, 0.0, 0.0], &[0, 0, 0], 1, TOL).unwrap_err().to_string();
        assert!(m.contains("DoFs 0 and 2") && m.contains("(0, 0)"), "{m}");
        let m = DofMap::from_dofs(&g, &[0.0, 0.0], &[2], 2, TOL).unwrap_err().to_string();
        assert!(m.contains("DoF 0 has component 2"), "{m}");
        let m = DofMap::interleaved(&g, &[0.0, 0.0, 0.1, 0.0], 2, TOL).unwrap_err().to_string();
        assert!(m.contains("DoF 2") && m.contains("(0.1, 0)"), "{m}");
        let map = DofMap::interleaved(&g, &g.node_coordinates(), 2, TOL).unwrap();
        assert!(map.to_lattice(&[1.0], &mut vec![0.0; g.num_nodes() * 2]).is_err());
    }
}
