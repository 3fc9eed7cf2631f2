//! The AFC loop's stability on a plant unlike its model (`docs/mismatch.md`).

use nalgebra::Matrix2;
use shared_types::model::Derived;
use shared_types::params::WmrParams;

/// The plant of factors `(mass, inertia, beta)` of `model`.
pub fn plant_of(model: &WmrParams, mass: f64, inertia: f64, beta: f64) -> WmrParams {
    WmrParams {
        chassis_mass: model.chassis_mass * mass,
        chassis_inertia: model.chassis_inertia * inertia,
        torque_constant: model.torque_constant_nominal * beta,
        ..*model
    }
}

/// Spectral radius of the AFC estimate's per-cycle map `β (I − α D M̄_p⁻¹)` for a model
/// `model` (D = diag of its M̄) on a plant `plant`.
pub fn afc_radius(model: &WmrParams, plant: &WmrParams, alpha: f64) -> f64 {
    let d = Derived::new(model).mbar;
    let dm = Matrix2::new(d[(0, 0)], 0.0, 0.0, d[(1, 1)]);
    let mp_inv = Derived::new(plant).mbar_inv;
    let a = (Matrix2::identity() - dm * mp_inv * alpha) * plant.beta();
    // Eigenvalues of a real 2×2 matrix.
    let (tr, det) = (a.trace(), a.determinant());
    let disc = tr * tr / 4.0 - det;
    if disc >= 0.0 {
        let s = disc.sqrt();
        (tr / 2.0 + s).abs().max((tr / 2.0 - s).abs())
    } else {
        det.abs().sqrt()
    }
}
