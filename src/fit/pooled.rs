//! Pooled fit per configuration: one `b` (and `k_e`, backlash) shared by all good takes of a
//! configuration, per-take `c` and `f` (the oil warms during a campaign), with a chi-square
//! consistency check; and the VFMin/VFMax bounds every VF take's inertance must respect.
//!
//! Why a precision-weighted mean of the per-take estimates is the joint fit. The takes are
//! independent, and each take's fit already estimated its own `c`, `f`, `F0`: the marginal
//! variance of its `b` is the Schur complement of those nuisance parameters. For (locally)
//! linear least squares the joint fit "shared b, per-take c and f" has exactly the profile
//! objective `sum_i (b - b_i)^2 / se_i^2`, whose minimum is the precision-weighted mean with
//! `se = (sum_i se_i^-2)^-1/2`. Its minimum value is the consistency chi-square with
//! `n - 1` degrees of freedom: when the takes disagree beyond their errors (p < 0.001) the
//! configuration is flagged `inconsistent` and the pooled error is inflated by the Birge
//! ratio `sqrt(chi2 / dof)`.

use super::uncertainty::{Estimate, chi2_sf};
use super::{Status, TakeFit};
use crate::runname::Config;

/// One pooled parameter of one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct PooledParameter {
    /// Configuration (`CF`, ...) or `all` for device-wide parameters (k_e, backlash).
    pub config: String,
    /// `b_kg`, `k_e_n_per_m` or `backlash_mm`.
    pub parameter: String,
    pub estimate: Estimate,
    pub n_takes: usize,
    pub chi2: f64,
    pub dof: usize,
    pub p_value: f64,
    pub consistent: bool,
}

/// Consistency threshold on the chi-square p-value.
pub const P_INCONSISTENT: f64 = 1e-3;

/// Precision-weighted mean of estimates with the consistency check.
pub fn pool(values: &[Estimate]) -> Option<(Estimate, f64, usize, f64)> {
    let good: Vec<&Estimate> =
        values.iter().filter(|e| e.se.is_finite() && e.se > 0.0 && e.value.is_finite()).collect();
    if good.is_empty() {
        return None;
    }
    let wsum: f64 = good.iter().map(|e| 1.0 / (e.se * e.se)).sum();
    let mean = good.iter().map(|e| e.value / (e.se * e.se)).sum::<f64>() / wsum;
    let chi2: f64 = good.iter().map(|e| ((e.value - mean) / e.se).powi(2)).sum();
    let dof = good.len() - 1;
    let p = if dof > 0 { chi2_sf(chi2, dof as f64) } else { 1.0 };
    let mut se = wsum.sqrt().recip();
    if p < P_INCONSISTENT && dof > 0 {
        se *= (chi2 / dof as f64).sqrt();
    }
    Some((Estimate::new(mean, se), chi2, dof, p))
}

fn good(f: &TakeFit) -> bool {
    f.status != Status::Failed && f.is_good()
}

/// Pooled parameters of a campaign, in a fixed order (configurations, then parameters).
pub fn pooled_parameters(fits: &[TakeFit]) -> Vec<PooledParameter> {
    let mut out = Vec::new();
    let mut push = |config: String, parameter: &str, vals: Vec<Estimate>| {
        if let Some((est, chi2, dof, p)) = pool(&vals) {
            out.push(PooledParameter {
                config,
                parameter: parameter.to_string(),
                estimate: est,
                n_takes: vals.len(),
                chi2,
                dof,
                p_value: p,
                consistent: p >= P_INCONSISTENT,
            });
        }
    };
    for cfg in Config::ALL {
        let takes: Vec<&TakeFit> = fits.iter().filter(|f| f.run.config == cfg && good(f)).collect();
        // A free VMI flywheel has no single inertance: its takes differ by design.
        if cfg != Config::VF {
            push(cfg.to_string(), "b_kg", takes.iter().filter_map(|f| f.b).collect());
        }
        push(cfg.to_string(), "k_e_n_per_m", takes.iter().filter_map(|f| f.k_e).collect());
        push(
            cfg.to_string(),
            "backlash_mm",
            takes.iter().filter_map(|f| f.backlash_m.map(|e| e.scaled(1e3))).collect(),
        );
    }
    // Series stiffness belongs to the hydraulics and the rod, not to the flywheel; the backlash
    // to the motor-flywheel coupling, measured on the encoder takes (the bare shaft, `Enco`)
    // and shared by every configuration.
    push("all".into(), "k_e_n_per_m", fits.iter().filter(|f| good(f)).filter_map(|f| f.k_e).collect());
    push(
        "all".into(),
        "backlash_mm",
        fits.iter().filter(|f| good(f)).filter_map(|f| f.backlash_m.map(|e| e.scaled(1e3))).collect(),
    );
    out
}

/// The pooled value of a parameter for a configuration, if any.
pub fn find<'a>(pooled: &'a [PooledParameter], config: &str, parameter: &str) -> Option<&'a PooledParameter> {
    pooled.iter().find(|p| p.config == config && p.parameter == parameter)
}

/// Flag VF takes whose effective inertance lies outside `[b(VFMin), b(VFMax)]` by more than
/// three combined standard errors (`b_outside_vmi_bounds`); returns how many were flagged.
pub fn check_vmi_bounds(fits: &mut [TakeFit], pooled: &[PooledParameter]) -> usize {
    let (Some(lo), Some(hi)) = (find(pooled, "VFMin", "b_kg"), find(pooled, "VFMax", "b_kg")) else {
        return 0;
    };
    let (lo, hi) = (lo.estimate, hi.estimate);
    let mut n = 0;
    for f in fits.iter_mut().filter(|f| f.run.config == Config::VF) {
        let Some(b) = f.b else { continue };
        let below = b.value < lo.value - 3.0 * b.se.hypot(lo.se);
        let above = b.value > hi.value + 3.0 * b.se.hypot(hi.se);
        if below || above {
            f.flag("b_outside_vmi_bounds");
            if f.status == Status::Ok {
                f.status = Status::Flagged;
            }
            n += 1;
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_mean_and_consistency() {
        // Two estimates 100 +- 1 and 104 +- 2: mean = (100 + 104/4)/(1 + 1/4) = 100.8,
        // se = 1/sqrt(1.25), chi2 = 0.8^2 + (3.2/2)^2 = 3.2, p = 0.0736.
        let (e, chi2, dof, p) = pool(&[Estimate::new(100.0, 1.0), Estimate::new(104.0, 2.0)]).unwrap();
        assert!((e.value - 100.8).abs() < 1e-12);
        assert!((e.se - 1.25f64.sqrt().recip()).abs() < 1e-12);
        assert!((chi2 - 3.2).abs() < 1e-12 && dof == 1);
        assert!((p - 0.073_638).abs() < 1e-5, "{p}");
        // Far apart: inconsistent, error inflated by the Birge ratio.
        let (e, chi2, _, p) = pool(&[Estimate::new(100.0, 1.0), Estimate::new(120.0, 1.0)]).unwrap();
        assert!(p < P_INCONSISTENT);
        assert!((e.se - (0.5f64).sqrt() * chi2.sqrt()).abs() < 1e-9);
    }
}
