//! Noise schedules `beta_t`, as diffusers defines them, and `alpha_bar_t = prod (1 - beta_s)`.

use burn::config::Config;

use crate::error::DiffusionError;

/// How the betas are spaced over the training timesteps.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum BetaSchedule {
    /// `linspace(beta_start, beta_end, T)` (float32, as torch spaces it).
    Linear,
    /// `linspace(sqrt(beta_start), sqrt(beta_end), T)^2` (float32).
    ScaledLinear,
    /// The Glide cosine schedule: `beta_i = min(1 - abar((i+1)/T) / abar(i/T), 0.999)` with
    /// `abar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2` (Diffusion Policy's choice).
    SquaredCosCapV2,
}

/// `torch.linspace(a, b, n, dtype=torch.float32)` to the bit, as diffusers makes its linear
/// betas: the ends rounded to f32, `step = (b - a) / (n - 1)` in f32, the first half counted up
/// from `a` (`a + step i`) and the second half down from `b` (`b - step (n - 1 - i)`), each one
/// fused multiply-add, as torch's x86 kernels (built with FMA) compute them.
fn linspace_f32(a: f64, b: f64, n: usize) -> Vec<f32> {
    let (start, end) = (a as f32, b as f32);
    if n == 1 {
        return vec![start];
    }
    let step = (end - start) / (n - 1) as f32;
    let half = n / 2;
    (0..n)
        .map(|i| {
            if i < half {
                step.mul_add(i as f32, start)
            } else {
                (-step).mul_add((n - 1 - i) as f32, end)
            }
        })
        .collect()
}

/// The betas of a schedule over `t` timesteps.
pub fn betas(
    schedule: BetaSchedule,
    t: usize,
    beta_start: f64,
    beta_end: f64,
) -> crate::Result<Vec<f64>> {
    let bad = |reason: String| Err(DiffusionError::Config { what: "beta schedule".into(), reason });
    if t == 0 {
        return bad("0 training timesteps".into());
    }
    if schedule != BetaSchedule::SquaredCosCapV2
        && !(0.0 < beta_start && beta_start <= beta_end && beta_end < 1.0)
    {
        return bad(format!(
            "beta_start {beta_start}, beta_end {beta_end}: need 0 < start <= end < 1"
        ));
    }
    Ok(match schedule {
        BetaSchedule::Linear => {
            linspace_f32(beta_start, beta_end, t).into_iter().map(f64::from).collect()
        }
        BetaSchedule::ScaledLinear => linspace_f32(beta_start.sqrt(), beta_end.sqrt(), t)
            .into_iter()
            .map(|b| f64::from(b * b))
            .collect(),
        BetaSchedule::SquaredCosCapV2 => {
            let abar = |x: f64| ((x + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
            (0..t)
                .map(|i| {
                    (1.0 - abar((i + 1) as f64 / t as f64) / abar(i as f64 / t as f64)).min(0.999)
                })
                .collect()
        }
    })
}

/// `trained` when given (checked: T values in (0, 1)), else the schedule's betas.
pub fn resolve_betas(
    schedule: BetaSchedule,
    t: usize,
    beta_start: f64,
    beta_end: f64,
    trained: Option<&[f64]>,
) -> crate::Result<Vec<f64>> {
    match trained {
        None => betas(schedule, t, beta_start, beta_end),
        Some(b) if b.len() != t => Err(DiffusionError::Config {
            what: "trained_betas".into(),
            reason: format!("{} betas for {t} training timesteps", b.len()),
        }),
        Some(b) => match b.iter().position(|&x| !(x > 0.0 && x < 1.0)) {
            Some(i) => Err(DiffusionError::Config {
                what: "trained_betas".into(),
                reason: format!("beta {i} is {}, outside (0, 1)", b[i]),
            }),
            None => Ok(b.to_vec()),
        },
    }
}

/// `alpha_bar_t = prod_{s <= t} (1 - beta_s)` as diffusers holds it: float32 betas, `1 - beta`
/// in float32, the product accumulated in f64 (torch's cumprod accumulator) and stored as
/// float32 (its step coefficients are float32 too; matching them is what parity means).
pub fn alphas_cumprod(betas: &[f64]) -> Vec<f32> {
    let mut acc = 1.0f64;
    betas
        .iter()
        .map(|&b| {
            acc *= (1.0 - b as f32) as f64;
            acc as f32
        })
        .collect()
}
