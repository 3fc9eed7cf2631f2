//! What the heading-aware search (`search`) and the corner lattice (`corners`) share:
//! the headings a ray takes and the cells a ray may land in. Both searches use them, so
//! they live below both.

use crate::grid::Grid;

/// Directions a ray of the heading-aware search takes (every 3°).
pub const HEADINGS: usize = 120;

/// Whether the cell's centre lets the robot turn there and reach any point of the cell
/// on the spot: the circle clears it by half a cell diagonal more than it needs.
pub(crate) fn landing(grid: &Grid, cell: (usize, usize)) -> bool {
    grid.clearance_at(cell) >= grid.radius() + grid.resolution() * std::f64::consts::FRAC_1_SQRT_2
}
