//! Each kind of bad input is its own error kind (the bindings map each kind to its own Python
//! class), and none of them panics.

use afsi_core::fastdiag::mass_stiffness_1d;
use afsi_core::{Banded, CoreError, DofMap, Grid, Kernel, Kron, Plan, DEFAULT_LOCATE_TOL};

fn grid() -> Grid {
    Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 4], 2).unwrap()
}

#[test]
fn a_bad_grid_is_invalid_grid() {
    for e in [
        Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 4], 3),
        Grid::new(&[0.0, 0.0], &[1.0, 0.0], &[4, 4], 2),
        Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[0, 4], 2),
        Grid::new(&[0.0], &[1.0], &[4], 2),
    ] {
        assert!(matches!(e, Err(CoreError::InvalidGrid(_))), "{e:?}");
    }
}

#[test]
fn a_bad_order_in_the_1d_matrices_is_an_error_not_a_panic() {
    for order in [0, 3, 7] {
        let e = mass_stiffness_1d(4, order, 0.25).unwrap_err();
        assert!(matches!(e, CoreError::InvalidGrid(_)) && e.to_string().contains("order must be 1 or 2"), "{e}");
    }
    assert!(mass_stiffness_1d(4, 2, 0.25).is_ok());
}

#[test]
fn an_off_lattice_dof_is_not_on_lattice_and_a_bad_map_is_invalid_dof_map() {
    let g = grid();
    let e = DofMap::from_dofs(&g, &[0.5, 0.3], &[0], 1, DEFAULT_LOCATE_TOL).unwrap_err();
    assert!(matches!(e, CoreError::NotOnLattice(_)), "{e:?}");
    let e = DofMap::from_dofs(&g, &[0.0, 0.0, 0.0, 0.0], &[0, 0], 1, DEFAULT_LOCATE_TOL).unwrap_err();
    assert!(matches!(e, CoreError::InvalidDofMap(_)), "{e:?}");
    // Too many components for the slot count to fit in memory: an error, not an overflow.
    for ncomp in [usize::MAX, usize::MAX / 8] {
        let e = DofMap::from_dofs(&g, &[0.0, 0.0], &[0], ncomp, DEFAULT_LOCATE_TOL).unwrap_err();
        assert!(matches!(e, CoreError::InvalidDofMap(_)), "{e:?}");
        let e = DofMap::interleaved(&g, &[0.0, 0.0], ncomp, DEFAULT_LOCATE_TOL).unwrap_err();
        assert!(matches!(e, CoreError::InvalidDofMap(_)), "{e:?}");
    }
}

#[test]
fn a_point_outside_is_point_outside_box_naming_the_first_and_counting_them() {
    let g = grid();
    let e = Plan::new(&g, Kernel::Ib4, &[0.5, 0.5, 1.5, 0.5, 0.5, -1.0]).unwrap_err();
    match &e {
        CoreError::PointOutsideBox { index, count, .. } => assert_eq!((*index, *count), (1, 2)),
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().starts_with("Lagrangian point 1 at (1.5, 0.5) is outside the box [0, 1] x [0, 1]"), "{e}");
    let mut x = vec![0.5, 1.0 + 0.01, 0.5, 1.2];
    let e = g.clip_to_box(&mut x, 0.1).unwrap_err();
    assert!(matches!(e, CoreError::PointOutsideBox { index: 1, count: 1, .. }), "{e:?}");
}

#[test]
fn an_unknown_kernel_and_bad_shapes_are_their_own_kinds() {
    assert!(matches!(Kernel::from_name("ib5"), Err(CoreError::UnknownKernel(_))));
    assert!(matches!(Plan::new(&grid(), Kernel::Ib4, &[0.5, 0.5, 0.5]), Err(CoreError::Shape(_))));
}

#[test]
fn empty_kronecker_factors_apply_without_panicking() {
    let empty_rows = Banded::from_csr(0, 3, &[0], &[], &[]).unwrap();
    let k = Kron::new(vec![empty_rows]).unwrap();
    assert_eq!(k.output_len(), 0);
    k.apply(&[1.0, 2.0, 3.0], &mut []).unwrap();
    let empty_cols = Banded::from_csr(2, 0, &[0, 0, 0], &[], &[]).unwrap();
    let k = Kron::new(vec![empty_cols, Banded::from_csr(1, 1, &[0, 1], &[0], &[2.0]).unwrap()]).unwrap();
    let mut y = [7.0, 7.0];
    k.apply(&[], &mut y).unwrap();
    assert_eq!(y, [0.0, 0.0]);
}
