//! The learning-rate schedule: a factor of the peak learning rates as a pure function of
//! the step, so that a resumed run needs no scheduler state.
//!
//! - warm-up: the factor grows linearly from `1 / warmup_steps` to 1 over the first
//!   `warmup_steps` steps;
//! - then `constant` (1), `step` (multiplied by `gamma` every `step_size` steps after the
//!   warm-up; the reference code's step schedule) or `cosine` (from 1 down to `min_factor`
//!   at the last step).

use serde::{Deserialize, Serialize};

/// The shape of the schedule after the warm-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// The peak learning rate throughout.
    Constant,
    /// Multiplied by `gamma` every `step_size` steps.
    Step,
    /// Cosine annealing to `min_factor`.
    Cosine,
}

/// The schedule (`[schedule]` of a training config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Constant, step or cosine.
    pub kind: ScheduleKind,
    /// Linear warm-up steps (0: none).
    pub warmup_steps: u64,
    /// `step`: steps between decays (after the warm-up).
    pub step_size: u64,
    /// `step`: the decay factor.
    pub gamma: f64,
    /// `cosine`: the final factor.
    pub min_factor: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            kind: ScheduleKind::Constant,
            warmup_steps: 0,
            step_size: 1000,
            gamma: 0.1,
            min_factor: 0.0,
        }
    }
}

impl ScheduleConfig {
    /// The factor of the peak learning rates at `step` (0-based) of `total` steps.
    pub fn factor(&self, step: u64, total: u64) -> f64 {
        if step < self.warmup_steps {
            return (step + 1) as f64 / self.warmup_steps as f64;
        }
        let after = step - self.warmup_steps;
        match self.kind {
            ScheduleKind::Constant => 1.0,
            ScheduleKind::Step => {
                let decays = after / self.step_size.max(1);
                self.gamma.powi(i32::try_from(decays).unwrap_or(i32::MAX))
            }
            ScheduleKind::Cosine => {
                let span = total.saturating_sub(self.warmup_steps).saturating_sub(1);
                if span == 0 {
                    return 1.0;
                }
                let t = (after as f64 / span as f64).min(1.0);
                self.min_factor
                    + (1.0 - self.min_factor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
        }
    }

    /// Checks the ranges; `Err((key, message))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if self.kind == ScheduleKind::Step && self.step_size == 0 {
            return Err(("schedule.step_size".into(), "must be at least 1".into()));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return Err((
                "schedule.gamma".into(),
                format!("must be positive, got {}", self.gamma),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_factor) {
            return Err((
                "schedule.min_factor".into(),
                format!("must be in [0, 1], got {}", self.min_factor),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_then_step() {
        let s = ScheduleConfig {
            kind: ScheduleKind::Step,
            warmup_steps: 4,
            step_size: 10,
            gamma: 0.5,
            ..ScheduleConfig::default()
        };
        let f: Vec<f64> = [0, 1, 3, 4, 13, 14, 24].map(|i| s.factor(i, 100)).to_vec();
        assert_eq!(f, [0.25, 0.5, 1.0, 1.0, 1.0, 0.5, 0.25]);
    }

    #[test]
    fn cosine_ends_at_min_factor() {
        let s = ScheduleConfig {
            kind: ScheduleKind::Cosine,
            warmup_steps: 0,
            min_factor: 0.1,
            ..ScheduleConfig::default()
        };
        assert_eq!(s.factor(0, 11), 1.0);
        assert!((s.factor(5, 11) - 0.55).abs() < 1e-12);
        assert!((s.factor(10, 11) - 0.1).abs() < 1e-12);
        assert!(
            (s.factor(50, 11) - 0.1).abs() < 1e-12,
            "past the end it stays"
        );
        assert_eq!(s.factor(0, 1), 1.0);
    }
}
