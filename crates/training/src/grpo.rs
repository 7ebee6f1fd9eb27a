//! GRPO refinement of the Pointing head (paper, Method 3.3), as written there.
//!
//! The policy is a Gaussian with centre `mu = p_hat` (the head's output) and
//! learned `sigma = exp(s)` (the head's `log_sigma`). For each sample, M
//! actions `a_i = clip(mu + sigma eps_i, 0, 1)` are drawn; the reward is 1 when
//! `a_i` lies in the target box and `0.5 max(0, 1 - d_i / rho)` otherwise, with
//! `d_i` the Euclidean distance from `a_i` to the box. The group-normalized
//! advantage `A_i = (r_i - mean r) / (std r + eps)` (population std over the
//! M samples of one image) is a constant (stop-gradient). The loss is
//!
//! ```text
//! L = -1/M sum_i A_i log pi(a_i | mu, sigma)
//!     + l_sft SmoothL1(mu, p*) + l_kl KL(N(mu, sigma) || N(mu_ref, sigma_ref)) + l_sigma L_sigma
//! ```
//!
//! with the diagonal Gaussian density evaluated at the (clipped) action, the
//! reference being the head frozen at the start of refinement, and
//! `L_sigma = mean(sigma^2)`, which keeps exploration noise from growing
//! without bound (the paper names the regulariser without its form; this is
//! our reading).

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::Result;
use pvla_grounding::losses;
use pvla_grounding::metrics::point_in_box;

/// GRPO hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrpoConfig {
    /// M, samples per image.
    pub samples: usize,
    /// rho, the distance at which the shaped reward reaches 0.
    pub rho: f64,
    /// lambda_sft.
    pub lambda_sft: f64,
    /// lambda_kl.
    pub lambda_kl: f64,
    /// lambda_sigma.
    pub lambda_sigma: f64,
    /// eps in the advantage denominator.
    pub eps: f64,
    /// SmoothL1 beta of the SFT term.
    pub smooth_l1_beta: f64,
}

impl Default for GrpoConfig {
    fn default() -> Self {
        Self {
            samples: 8,
            rho: 0.2,
            lambda_sft: 0.1,
            lambda_kl: 0.01,
            lambda_sigma: 0.01,
            eps: 1e-6,
            smooth_l1_beta: 0.05,
        }
    }
}

/// Distance from `p` to box `b` (0 inside).
pub fn box_gap(p: [f32; 2], b: [f32; 4]) -> f64 {
    let dx = (b[0] - p[0]).max(0.0).max(p[0] - b[2]);
    let dy = (b[1] - p[1]).max(0.0).max(p[1] - b[3]);
    f64::from(dx.hypot(dy))
}

/// The paper's reward of one action.
pub fn reward(a: [f32; 2], b: [f32; 4], rho: f64) -> f64 {
    if point_in_box(a, b) {
        1.0
    } else {
        0.5 * (1.0 - box_gap(a, b) / rho).max(0.0)
    }
}

/// Group-normalized advantages of one group.
pub fn advantages(rewards: &[f64], eps: f64) -> Vec<f64> {
    let n = rewards.len() as f64;
    let mean = rewards.iter().sum::<f64>() / n;
    let std = (rewards.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    rewards.iter().map(|r| (r - mean) / (std + eps)).collect()
}

/// What one GRPO step computed, besides the loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrpoStats {
    /// Mean reward over all samples.
    pub mean_reward: f64,
    /// Fraction of sampled actions inside their box.
    pub in_box: f64,
}

/// The GRPO loss for centres `mu` [B, 2], log-sigma `s` [2], reference centres
/// `mu_ref` [B, 2] and `s_ref` [2] (constants), boxes and supervised targets.
#[allow(clippy::too_many_arguments)]
pub fn grpo_loss(
    mu: &Tensor,
    s: &Tensor,
    mu_ref: &Tensor,
    s_ref: &Tensor,
    boxes: &[[f32; 4]],
    targets: &[[f32; 2]],
    cfg: &GrpoConfig,
    seed: u64,
) -> Result<(Tensor, GrpoStats)> {
    let dev: &Device = mu.device();
    let b = boxes.len();
    let m = cfg.samples.max(2);
    let mu_v = mu.to_vec2::<f32>()?;
    let sigma_v = s.exp()?.to_vec1::<f32>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut actions = Vec::with_capacity(b * m * 2);
    let mut adv = Vec::with_capacity(b * m);
    let (mut rsum, mut inbox) = (0.0, 0usize);
    for (i, bx) in boxes.iter().enumerate() {
        let mut rs = Vec::with_capacity(m);
        for _ in 0..m {
            let mut a = [0f32; 2];
            for (d, ad) in a.iter_mut().enumerate() {
                let e: f32 = StandardNormal.sample(&mut rng);
                *ad = (mu_v[i][d] + sigma_v[d] * e).clamp(0.0, 1.0);
            }
            let r = reward(a, *bx, cfg.rho);
            inbox += usize::from(point_in_box(a, *bx));
            rsum += r;
            rs.push(r);
            actions.extend(a);
        }
        adv.extend(advantages(&rs, cfg.eps).into_iter().map(|x| x as f32));
    }
    let actions = Tensor::from_vec(actions, (b, m, 2), dev)?;
    let adv = Tensor::from_vec(adv, (b, m), dev)?; // constants: sg(A)
    // log N(a | mu, sigma) summed over x and y.
    let sigma = s.exp()?;
    let diff = actions.broadcast_sub(&mu.unsqueeze(1)?)?;
    let z2 = diff.broadcast_div(&sigma)?.sqr()?;
    let log_pi =
        ((z2 * -0.5)?.broadcast_sub(s)? - 0.5 * (2.0 * std::f64::consts::PI).ln())?.sum(2)?; // [B, M]
    let pg = (adv * log_pi)?.mean_all()?.neg()?;
    let target = Tensor::from_vec(
        targets.iter().flatten().copied().collect::<Vec<f32>>(),
        (b, 2),
        dev,
    )?;
    let sft = losses::smooth_l1(mu, &target, cfg.smooth_l1_beta)?;
    // KL(N(mu, sigma) || N(mu_ref, sigma_ref)) per dimension, summed, mean over the batch.
    let sigma_ref = s_ref.exp()?;
    let var_ratio = sigma.sqr()?.broadcast_div(&sigma_ref.sqr()?)?; // [2]
    let mean_term = (mu - mu_ref)?
        .sqr()?
        .broadcast_div(&(sigma_ref.sqr()? * 2.0)?)?; // [B, 2]
    let log_term = (s_ref - s)?; // [2]
    let per_dim = mean_term.broadcast_add(&((log_term + (var_ratio * 0.5)?)? - 0.5)?)?;
    let kl = per_dim.sum(1)?.mean_all()?;
    let sig_reg = sigma.sqr()?.mean_all()?;
    let loss = (((pg + (sft * cfg.lambda_sft)?)? + (kl * cfg.lambda_kl)?)?
        + (sig_reg * cfg.lambda_sigma)?)?;
    Ok((
        loss,
        GrpoStats {
            mean_reward: rsum / (b * m) as f64,
            in_box: inbox as f64 / (b * m) as f64,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_and_advantage_hand_values() {
        let b = [0.4, 0.4, 0.6, 0.6];
        assert_eq!(reward([0.5, 0.5], b, 0.2), 1.0);
        // 0.1 right of the box: 0.5 (1 - 0.1 / 0.2) = 0.25.
        assert!((reward([0.7, 0.5], b, 0.2) - 0.25).abs() < 1e-6);
        assert_eq!(reward([0.9, 0.9], b, 0.2), 0.0);
        let a = advantages(&[1.0, 0.0], 0.0);
        assert_eq!(a, vec![1.0, -1.0]);
    }

    #[test]
    fn policy_gradient_moves_the_centre_towards_reward() {
        let dev = Device::Cpu;
        let mu =
            candle_core::Var::from_tensor(&Tensor::new(&[[0.7f32, 0.5]], &dev).unwrap()).unwrap();
        let s = Tensor::new(&[-2.5f32, -2.5], &dev).unwrap();
        let cfg = GrpoConfig {
            lambda_sft: 0.0,
            lambda_kl: 1.0,
            lambda_sigma: 0.0,
            samples: 64,
            ..GrpoConfig::default()
        };
        let (loss, _) = grpo_loss(
            mu.as_tensor(),
            &s,
            &mu.as_tensor().detach(),
            &s,
            &[[0.4, 0.4, 0.6, 0.6]],
            &[[0.5, 0.5]],
            &cfg,
            3,
        )
        .unwrap();
        let g = loss.backward().unwrap();
        let gx = g.get(mu.as_tensor()).unwrap().to_vec2::<f32>().unwrap()[0][0];
        // Actions to the left are rewarded more: descending the loss moves mu left (gradient > 0).
        assert!(gx > 0.0, "{gx}");
    }
}
