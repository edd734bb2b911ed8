//! The parameters and outcome of a refinement.

use crate::error::{Error, Result};

/// The loss ρ applied to the squared reprojection error of each match.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustLoss {
    /// ρ(s) = s: plain least squares (maximum likelihood without outliers).
    Squared,
    /// Huber's loss with this scale c in pixels.
    Huber(f64),
    /// The Cauchy (Lorentzian) loss with this scale c in pixels.
    Cauchy(f64),
}

impl RobustLoss {
    /// ρ(s) and ρ'(s) of a squared residual s (pixels²).
    pub(super) fn eval(self, s: f64) -> (f64, f64) {
        match self {
            Self::Squared => (s, 1.0),
            Self::Huber(c) if s <= c * c => (s, 1.0),
            Self::Huber(c) => (2.0 * c * s.sqrt() - c * c, c / s.sqrt()),
            Self::Cauchy(c) => ((c * c) * (s / (c * c)).ln_1p(), 1.0 / (1.0 + s / (c * c))),
        }
    }

    pub(super) fn scale(self) -> Option<f64> {
        match self {
            Self::Squared => None,
            Self::Huber(c) | Self::Cauchy(c) => Some(c),
        }
    }
}

/// Parameters of the refinement (see the module docs for their role).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Most Levenberg-Marquardt steps tried.
    pub max_iters: usize,
    /// k: weight of an edge's length error against a reprojection error at the mean depth.
    pub stiffness: f64,
    /// b: weight of the curvature-variation prior (see the module docs); 0 turns it off.
    pub bending: f64,
    /// ρ of the reprojection errors.
    pub loss: RobustLoss,
    /// Relative decrease of E below which the fit has converged (the stopping rule in the module docs).
    pub tolerance: f64,
}

impl Default for RefineParams {
    /// Chosen on synthetic cylinder bends (0-1 px noise, 5 % wrong matches)
    /// and the Kinect paper sequence; see benches/README.md.
    fn default() -> Self {
        Self { max_iters: 200, stiffness: 30.0, bending: 0.07, loss: RobustLoss::Cauchy(3.0), tolerance: 1e-7 }
    }
}

impl RefineParams {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<()> {
        if self.max_iters == 0 {
            return Err(Error::OutOfRange { name: "refine max_iters", value: 0.0, range: ">= 1" });
        }
        let positive = [("refine stiffness", self.stiffness), ("refine tolerance", self.tolerance)];
        let scale = self.loss.scale().map(|c| ("robust loss scale (px)", c));
        for (name, value) in positive.into_iter().chain(scale) {
            if !(value.is_finite() && value > 0.0) {
                return Err(Error::OutOfRange { name, value, range: "finite, > 0" });
            }
        }
        if !(self.bending.is_finite() && self.bending >= 0.0) {
            return Err(Error::OutOfRange { name: "refine bending", value: self.bending, range: "finite, >= 0" });
        }
        Ok(())
    }
}

/// The pixels per unit of normalised image coordinate: the upper 2 x 2 of K.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelScale {
    /// f_x, pixels.
    pub fx: f64,
    /// f_y, pixels.
    pub fy: f64,
    /// The skew s, pixels.
    pub skew: f64,
}

impl PixelScale {
    /// Checks that the focal lengths are finite and positive and the skew finite.
    pub fn new(fx: f64, fy: f64, skew: f64) -> Result<Self> {
        for (name, value) in [("fx", fx), ("fy", fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(Error::OutOfRange { name, value, range: "finite, > 0 px" });
            }
        }
        if !skew.is_finite() {
            return Err(Error::OutOfRange { name: "skew", value: skew, range: "finite" });
        }
        Ok(Self { fx, fy, skew })
    }

    pub(super) fn matrix(self) -> nalgebra::Matrix2<f64> {
        nalgebra::Matrix2::new(self.fx, self.skew, 0.0, self.fy)
    }
}

/// Why a refinement kept its input shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotConverged {
    /// `max_iters` steps were tried before the stopping rule was met.
    IterationLimit,
    /// No step lowered the objective, even with λ at its limit.
    Stalled,
    /// The damped normal matrix could not be factorised.
    Factorisation,
    /// A visible particle of the input shape is not in front of the camera.
    BehindCamera,
}

impl NotConverged {
    /// The reason in words.
    pub fn describe(self) -> &'static str {
        match self {
            Self::IterationLimit => "the iteration limit (RefineParams.max_iters) was reached before the fit converged",
            Self::Stalled => "no step lowered the objective (stalled)",
            Self::Factorisation => "the damped normal matrix was not positive definite",
            Self::BehindCamera => "a visible particle of the start shape is behind the camera",
        }
    }
}

/// What one refinement did.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOutcome {
    /// Levenberg-Marquardt steps tried.
    pub iterations: usize,
    /// None when the stopping rule was met; otherwise why the input was kept.
    pub failure: Option<NotConverged>,
    /// E of the input shape (over the matches the refinement used).
    pub cost_before: f64,
    /// E of the returned shape (over the matches the refinement used).
    pub cost_after: f64,
    /// |r_i| of the returned shape, pixels, one per visible particle (in the
    /// order of [`Observations::ids`](crate::tracker::Observations::ids)).
    pub residuals_px: Vec<f64>,
    /// The largest |(|x_i - x_j| - l_ij)| / l_ij over the A-constraints of the returned shape.
    pub max_strain: f64,
    /// Matches flagged as wrong ([`Screen`](super::Screen); from-scratch inference and
    /// [`refine_screened`](super::refine_screened) only), left out of the Particle-SfT
    /// start and of the refinement (unless it did not converge without them).
    pub screened_out: usize,
}

impl RefineOutcome {
    /// True when the stopping rule was met (the refined shape was returned).
    pub fn converged(&self) -> bool {
        self.failure.is_none()
    }
}
