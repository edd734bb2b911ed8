//! Fit quality of a tracked shape: how well it explains its matches and keeps its template's lengths.
//!
//! `converged` only says that RMS(v) ≤ ε: Algorithm 1 also comes to rest on a shape that explains wrong
//! matches badly (random pixels pull the sheet apart, then the constraints and the lines of sight balance).
//! These measures say whether the resting shape is believable:
//!
//! * reprojection error of the matches: the angle θ_i between the line of sight l_i of match i and the
//!   direction of its particle x_i, θ_i = atan2(|l_i × x_i|, l_i · x_i) (radians; times the focal length
//!   it is the pixel error near the principal point; a particle behind the camera gives θ > 90°);
//! * particles at or behind the camera plane (z ≤ 0);
//! * relative edge-length error of the A-constraints, (|x_i - x_j| - l_ij) / l_ij (the sheet is
//!   isometric: a few per cent is noise, tens of per cent is a torn fit);
//! * of the known (gripped) particles that are also matched, the largest angle between the match's line
//!   of sight and the direction of the known point: the fit pins known particles, so this is where the
//!   robot's forward kinematics and the image disagree (a slipped grasp, a wrong camera pose), which the
//!   other matches hide from the RMS.

use crate::constraints::Constraints;
use crate::template::Vec3;
use crate::tracker::{KnownPoints, Observations, Tracker};

/// How well a shape explains its matches and keeps its template's lengths (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FitQuality {
    /// Number of matches (visible particles) the fit was given.
    pub matches: usize,
    /// RMS over the matches of the angle between line of sight and particle direction, radians (0 without matches).
    pub reprojection_rms_rad: f64,
    /// The largest of those angles, radians (0 without matches).
    pub reprojection_max_rad: f64,
    /// Particles at or behind the camera plane (z ≤ 0).
    pub behind_camera: usize,
    /// RMS of the relative length errors of the A-constraints (mesh edges).
    pub strain_rms: f64,
    /// The largest absolute relative length error of the A-constraints.
    pub strain_max: f64,
    /// Known particles that are also matched.
    pub known_matched: usize,
    /// Of those, the largest angle between the match's line of sight and the known point's direction,
    /// radians (0 when none is matched).
    pub known_reprojection_max_rad: f64,
    /// The particle of `known_reprojection_max_rad` (None when no known particle is matched).
    pub known_worst: Option<usize>,
}

/// The [`FitQuality`] of `shape` for the matches `obs` (unit lines of sight), the known points `known`
/// and the template's `constraints`.
pub fn fit_quality(shape: &[Vec3], obs: &Observations, known: &KnownPoints, constraints: &Constraints) -> FitQuality {
    let (mut sum_sq, mut max_angle) = (0.0_f64, 0.0_f64);
    for (&i, l) in obs.ids().iter().zip(obs.rays()) {
        let x = shape[i];
        let angle = l.cross(&x).norm().atan2(l.dot(&x));
        sum_sq += angle * angle;
        max_angle = max_angle.max(angle);
    }
    let (mut strain_sq, mut strain_max, mut edges) = (0.0_f64, 0.0_f64, 0_usize);
    for k in (0..constraints.len()).filter(|&k| constraints.strength(k) >= 1.0) {
        let [i, j] = constraints.pair(k);
        let strain = ((shape[i] - shape[j]).norm() - constraints.rest_length(k)) / constraints.rest_length(k);
        strain_sq += strain * strain;
        strain_max = strain_max.max(strain.abs());
        edges += 1;
    }
    let rms = |sum: f64, count: usize| if count == 0 { 0.0 } else { (sum / count as f64).sqrt() };
    let (known_matched, known_reprojection_max_rad, known_worst) = known_agreement(shape.len(), obs, known);
    FitQuality {
        matches: obs.len(),
        reprojection_rms_rad: rms(sum_sq, obs.len()),
        reprojection_max_rad: max_angle,
        behind_camera: shape.iter().filter(|p| p.z <= 0.0).count(),
        strain_rms: rms(strain_sq, edges),
        strain_max,
        known_matched,
        known_reprojection_max_rad,
        known_worst,
    }
}

/// Of the known particles that are also matched: their count, the largest angle between such a match's
/// line of sight and its known point's direction, and that particle (each match found through a
/// per-particle table: linear in the particles).
fn known_agreement(n: usize, obs: &Observations, known: &KnownPoints) -> (usize, f64, Option<usize>) {
    let mut matched = vec![usize::MAX; n];
    for (k, &j) in obs.ids().iter().enumerate() {
        matched[j] = k;
    }
    let (mut count, mut max_angle, mut worst) = (0, 0.0_f64, None);
    for (&i, point) in known.ids().iter().zip(known.points()) {
        let Some(ray) = obs.rays().get(matched[i]) else { continue };
        let angle = ray.cross(point).norm().atan2(ray.dot(point));
        count += 1;
        if worst.is_none() || angle > max_angle {
            (max_angle, worst) = (angle, Some(i));
        }
    }
    (count, max_angle, worst)
}

impl Tracker {
    /// The [`FitQuality`] of the stored shape (the result of the last call) for the matches `obs` and
    /// the known points `known`.
    pub fn quality(&self, obs: &Observations, known: &KnownPoints) -> FitQuality {
        fit_quality(self.shape(), obs, known, self.constraints())
    }
}
