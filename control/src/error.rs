//! One error type for every design routine, so callers (the tuner, the daemon's gain
//! validation) can report exactly what was wrong with a request.

use thiserror::Error;

/// What was wrong with a design request or its data; the message names the matrix, pole
/// or parameter.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControlError {
    /// Matrices or vectors of sizes that do not fit together (which, and their sizes).
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// A NaN or infinite entry in the named input.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// An unstable mode cannot be moved by the input: no stabilizing gain exists.
    #[error("(A, B) is not stabilizable: {0}")]
    NotStabilizable(String),
    /// An unstable mode is invisible to the state weight Q: the Riccati solution is not stabilizing.
    #[error("(A, Q) is not detectable: {0}")]
    NotDetectable(String),
    /// Pole placement needs every mode controllable.
    #[error("(A, B) is not controllable: {0}")]
    NotControllable(String),
    /// The input weight of an LQR design must be positive definite.
    #[error("R is not positive definite")]
    RNotPositiveDefinite,
    /// The state weight of an LQR design must be symmetric positive semidefinite.
    #[error("Q is not symmetric positive semidefinite")]
    QNotPositiveSemidefinite,
    /// A pole set of another size than the state.
    #[error("wrong number of poles: {got} given, the system has {expected} states")]
    PoleCount {
        /// The number of states, so of poles to place.
        expected: usize,
        /// The number of poles given.
        got: usize,
    },
    /// A real gain can only place complex poles in conjugate pairs.
    #[error("complex pole {0} has no conjugate partner in the set")]
    UnpairedPole(String),
    /// An iterative solver (Riccati, Schur) ran out of iterations.
    #[error("solver did not converge: {0}")]
    NoConvergence(String),
    /// A solution that does not satisfy its equation closely enough to be trusted.
    #[error("residual check failed: relative residual {residual:e} > {tolerance:e}")]
    Residual {
        /// The relative residual of the solution.
        residual: f64,
        /// The largest residual accepted.
        tolerance: f64,
    },
    /// A pole table name other than `bessel`, `itae` (and their `-5` forms).
    #[error("unknown pole table: {0}")]
    UnknownPoleSet(String),
    /// Recorded data unfit for a data-driven design (too short, rank-deficient, …).
    #[error("data: {0}")]
    Data(String),
    /// A design or model parameter out of its range (which, and its value).
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// A pole asked for more often than the number of independent inputs allows.
    #[error("pole {pole} is repeated {multiplicity} times, more than rank(B) = {rank_b} allows")]
    PoleMultiplicity {
        /// The repeated pole.
        pole: String,
        /// How many times it is asked for.
        multiplicity: usize,
        /// The rank of B, the most times one pole can be placed.
        rank_b: usize,
    },
    /// A pole specification (`table:ts` or a list) that does not parse.
    #[error("bad pole specification: {0}")]
    BadPoleSpec(String),
}

/// The result of every fallible routine of this crate.
pub type Result<T> = std::result::Result<T, ControlError>;

/// Fail with `NonFinite(what)` if any entry of `m` is NaN or infinite.
///
/// # Errors
/// [`ControlError::NonFinite`] naming `what`.
pub fn check_finite(m: &nalgebra::DMatrix<f64>, what: &'static str) -> Result<()> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ControlError::NonFinite(what))
    }
}
