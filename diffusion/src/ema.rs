//! Exponential moving average of model weights, with diffusers' / Diffusion Policy's EMAModel
//! schedule: `decay = clamp(1 - (1 + step / inv_gamma)^-power, min, max)` for
//! `step = optimisation_step - update_after_step - 1 > 0` (0 before). Trainable parameters are
//! averaged, non-trainable ones (e.g. BatchNorm statistics) copied. The EMA copy lives on the
//! non-autodiff device and is the model used for evaluation.

use std::collections::HashMap;

use burn::config::Config;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;

/// EMA schedule parameters (Diffusion Policy's defaults with the paper's power 0.75).
#[derive(Config, Debug)]
pub struct EmaConfig {
    /// Steps before averaging starts.
    #[config(default = 0)]
    pub update_after_step: usize,
    /// `inv_gamma`.
    #[config(default = 1.0)]
    pub inv_gamma: f64,
    /// `power`.
    #[config(default = 0.75)]
    pub power: f64,
    /// Lower clamp of the decay.
    #[config(default = 0.0)]
    pub min_value: f64,
    /// Upper clamp of the decay.
    #[config(default = 0.9999)]
    pub max_value: f64,
}

impl EmaConfig {
    /// The decay used at optimisation step `step` (0-based: the first update uses step 0).
    pub fn decay(&self, step: usize) -> f64 {
        let s = step as f64 - self.update_after_step as f64 - 1.0;
        if s <= 0.0 {
            return 0.0;
        }
        (1.0 - (1.0 + s / self.inv_gamma).powf(-self.power)).clamp(self.min_value, self.max_value)
    }
}

/// The averaged copy of a model.
#[derive(Clone, Debug)]
pub struct Ema<M> {
    /// The averaged model (non-autodiff).
    pub model: M,
    /// Updates done so far.
    pub step: usize,
    config: EmaConfig,
}

struct Collect(HashMap<ParamId, (Tensor<1>, bool)>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let trainable = t.is_require_grad();
        let flat = t.without_autodiff().detach().reshape([-1]);
        self.0.insert(param.id, (flat, trainable));
    }
}

struct Blend {
    online: HashMap<ParamId, (Tensor<1>, bool)>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some((online, trainable)) = self.online.remove(&param.id) else { return param };
        let decay = if trainable { self.decay } else { 0.0 };
        param.map(|ema| {
            let shape = ema.dims();
            let src = online.to_device(&ema.device()).reshape(shape);
            ema * decay + src * (1.0 - decay)
        })
    }
}

impl<M: Module> Ema<M> {
    /// Starts from a copy of `model` (made non-autodiff).
    pub fn new(model: &M, config: EmaConfig) -> Self {
        Self { model: model.valid(), step: 0, config }
    }

    /// The schedule.
    pub fn config(&self) -> &EmaConfig {
        &self.config
    }

    /// One update from the online model: `ema = decay * ema + (1 - decay) * online`.
    pub fn update(&mut self, online: &M) {
        let mut c = Collect(HashMap::new());
        online.visit(&mut c);
        let decay = self.config.decay(self.step);
        self.model = self.model.clone().map(&mut Blend { online: c.0, decay });
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Device;

    #[test]
    fn schedule_matches_diffusion_policy() {
        let c = EmaConfig::new();
        assert_eq!(c.decay(0), 0.0);
        assert_eq!(c.decay(1), 0.0);
        // step 2 -> s = 1: 1 - 2^-0.75.
        assert!((c.decay(2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-15);
        assert_eq!(c.decay(100_000_000), 0.9999);
        assert_eq!(EmaConfig::new().with_update_after_step(5).decay(6), 0.0);
    }

    #[test]
    fn averages_trainable_parameters() {
        let d = Device::flex().autodiff();
        let online: Linear = LinearConfig::new(2, 1).init(&d);
        let mut ema = Ema::new(&online, EmaConfig::new());
        let w0 = ema.model.weight.val().into_data().try_to_vec::<f32>().unwrap();
        // A new online model with shifted weights (same ParamIds).
        let moved = online.clone().map(&mut Shift(1.0));
        ema.update(&moved); // decay 0: copy
        ema.update(&moved); // decay 0: copy
        let moved2 = moved.clone().map(&mut Shift(1.0));
        ema.update(&moved2); // decay 1 - 2^-0.75 = 0.405
        let w: Vec<f32> = ema.model.weight.val().into_data().try_to_vec().unwrap();
        let k = (1.0 - 2f64.powf(-0.75)) as f32;
        for (a, b) in w.iter().zip(&w0) {
            let want = k * (b + 1.0) + (1.0 - k) * (b + 2.0);
            assert!((a - want).abs() < 1e-5, "{a} vs {want}");
        }
        assert!(!ema.model.weight.val().is_autodiff());
    }

    struct Shift(f32);
    impl ModuleMapper for Shift {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let s = self.0;
            // As an optimizer step does: a new leaf that still requires grad.
            p.map(|t| (t + s).detach().require_grad())
        }
    }
}
