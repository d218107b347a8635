//! The one error type of the core. Every message names the offending entity (DoF, point, axis)
//! and its coordinates, so that a user can find it in their mesh.

use std::fmt;

/// Errors raised by the coupling core.
#[derive(Debug, Clone, PartialEq)]
pub enum CoreError {
    /// A grid description that cannot define a lattice (wrong lengths, empty box, zero cells, ...).
    InvalidGrid(String),
    /// An unknown kernel name.
    UnknownKernel(String),
    /// A back-end DoF coordinate that is not a lattice point, or lies outside the box.
    NotOnLattice(String),
    /// Lagrangian points outside the box (or not finite): the message names the first one,
    /// `index` is its row and `count` the number of such points.
    PointOutsideBox {
        /// The message, naming the first point, its coordinates and the box.
        message: String,
        /// Row of the first point outside.
        index: usize,
        /// How many points are outside.
        count: usize,
    },
    /// Array lengths that do not agree with the grid or with each other.
    Shape(String),
    /// A DoF map that is inconsistent (two DoFs on the same lattice node and component, ...).
    InvalidDofMap(String),
    /// A linear solver that cannot be set up or applied.
    Solver(String),
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let msg = match self {
            CoreError::InvalidGrid(m)
            | CoreError::UnknownKernel(m)
            | CoreError::NotOnLattice(m)
            | CoreError::PointOutsideBox { message: m, .. }
            | CoreError::Shape(m)
            | CoreError::InvalidDofMap(m)
            | CoreError::Solver(m) => m,
        };
        f.write_str(msg)
    }
}

impl std::error::Error for CoreError {}

/// Formats a point as `(x, y[, z])` with enough digits to find it again.
pub(crate) fn fmt_point(p: &[f64]) -> String {
    let parts: Vec<String> = p.iter().map(|v| format!("{v}")).collect();
    format!("({})", parts.join(", "))
}
