//! AdamW whose moments are part of the training checkpoint.
//!
//! candle-nn's `AdamW` keeps its first and second moments private, so a run
//! resumed from a checkpoint would restart them at zero and take different
//! steps than the uninterrupted run. This optimizer applies the same update
//! (decoupled weight decay, bias-corrected moments) and saves its moments to a
//! safetensors file, so `resume` continues a stage exactly where it stopped.
//!
//! Tensor names in the file: `first_moment.{i}` and `second_moment.{i}`, `i`
//! the position of the variable in the stage's trainable list (which is
//! deterministic for a given model and stage config).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::error::Result;

/// AdamW hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// AdamW over a fixed list of variables, with savable state.
pub struct CheckpointedAdamW {
    vars: Vec<Var>,
    first: Vec<Var>,
    second: Vec<Var>,
    /// Updates taken so far (the `t` of the bias correction).
    steps: usize,
    params: AdamWParams,
}

impl candle_nn::Optimizer for CheckpointedAdamW {
    type Config = AdamWParams;

    /// Zero moments for every variable.
    fn new(vars: Vec<Var>, params: AdamWParams) -> candle_core::Result<Self> {
        let zeros = |v: &Var| Var::zeros(v.shape(), v.dtype(), v.device());
        let first = vars.iter().map(zeros).collect::<candle_core::Result<_>>()?;
        let second = vars.iter().map(zeros).collect::<candle_core::Result<_>>()?;
        Ok(Self {
            vars,
            first,
            second,
            steps: 0,
            params,
        })
    }

    /// One AdamW update from `grads`; variables without a gradient keep their
    /// value and moments.
    fn step(&mut self, grads: &GradStore) -> candle_core::Result<()> {
        self.steps += 1;
        let p = self.params;
        let t = self.steps as i32;
        let m_scale = 1.0 / (1.0 - p.beta1.powi(t));
        let v_scale = 1.0 / (1.0 - p.beta2.powi(t));
        for ((var, m), v) in self.vars.iter().zip(&self.first).zip(&self.second) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let next_m = ((m.as_tensor() * p.beta1)? + (g * (1.0 - p.beta1))?)?;
            let next_v = ((v.as_tensor() * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let m_hat = (&next_m * m_scale)?;
            let v_hat = (&next_v * v_scale)?;
            let update = (m_hat / (v_hat.sqrt()? + p.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - p.lr * p.weight_decay))?;
            var.set(&(decayed - (update * p.lr)?)?)?;
            m.set(&next_m)?;
            v.set(&next_v)?;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }
}

impl CheckpointedAdamW {
    /// Updates taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Writes the moments to `path` (safetensors).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (i, (m, v)) in self.first.iter().zip(&self.second).enumerate() {
            tensors.insert(format!("first_moment.{i}"), m.as_tensor().clone());
            tensors.insert(format!("second_moment.{i}"), v.as_tensor().clone());
        }
        candle_core::safetensors::save(&tensors, path)?;
        Ok(())
    }

    /// Restores moments saved by [`Self::save`] after `steps` updates. Every
    /// tensor is checked before any is written, so a bad file changes nothing.
    pub fn load(&mut self, path: &Path, steps: usize) -> Result<()> {
        let loaded = candle_core::safetensors::load(path, &self.vars_device()).map_err(|e| {
            pvla_backbone::BackboneError::Format {
                path: path.to_path_buf(),
                message: format!("cannot read optimizer state: {e}"),
            }
        })?;
        let expected = 2 * self.vars.len();
        if loaded.len() != expected {
            return Err(pvla_backbone::BackboneError::Format {
                path: path.to_path_buf(),
                message: format!(
                    "optimizer state holds {} tensors, this stage trains {} variables ({expected} moments)",
                    loaded.len(),
                    self.vars.len()
                ),
            }.into());
        }
        let mut updates = Vec::with_capacity(expected);
        for (i, var) in self.vars.iter().enumerate() {
            for (kind, slot) in [
                ("first_moment", &self.first[i]),
                ("second_moment", &self.second[i]),
            ] {
                let name = format!("{kind}.{i}");
                let t = loaded.get(&name).ok_or_else(|| {
                    pvla_backbone::BackboneError::MissingTensor {
                        file: PathBuf::from(path),
                        tensor: name.clone(),
                    }
                })?;
                if t.dims() != var.dims() {
                    return Err(pvla_backbone::BackboneError::TensorShape {
                        file: PathBuf::from(path),
                        tensor: name,
                        got: t.dims().to_vec(),
                        expected: var.dims().to_vec(),
                    }
                    .into());
                }
                updates.push((slot, t.to_dtype(var.dtype())?));
            }
        }
        for (slot, t) in updates {
            slot.set(&t)?;
        }
        self.steps = steps;
        Ok(())
    }

    fn vars_device(&self) -> candle_core::Device {
        self.vars
            .first()
            .map(|v| v.device().clone())
            .unwrap_or(candle_core::Device::Cpu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    /// Same update as candle-nn's AdamW, step for step.
    #[test]
    fn matches_candle_nn_adamw() {
        let dev = Device::Cpu;
        let init = Tensor::new(&[[0.5f32, -1.0], [2.0, 0.25]], &dev).unwrap();
        let ours = Var::from_tensor(&init).unwrap();
        let theirs = Var::from_tensor(&init).unwrap();
        let mut a = CheckpointedAdamW::new(vec![ours.clone()], AdamWParams::default()).unwrap();
        let mut b =
            candle_nn::AdamW::new(vec![theirs.clone()], candle_nn::ParamsAdamW::default()).unwrap();
        for _ in 0..5 {
            let la = ours.as_tensor().sqr().unwrap().sum_all().unwrap();
            a.step(&la.backward().unwrap()).unwrap();
            let lb = theirs.as_tensor().sqr().unwrap().sum_all().unwrap();
            b.step(&lb.backward().unwrap()).unwrap();
        }
        let diff = (ours.as_tensor() - theirs.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-6, "max difference {diff}");
    }

    #[test]
    fn save_load_restores_moments_and_rejects_mismatches() {
        let dev = Device::Cpu;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("optimizer.safetensors");
        let var = Var::from_tensor(&Tensor::new(&[1.0f32, 2.0, 3.0], &dev).unwrap()).unwrap();
        let mut opt = CheckpointedAdamW::new(vec![var.clone()], AdamWParams::default()).unwrap();
        let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        opt.save(&path).unwrap();

        let mut fresh = CheckpointedAdamW::new(vec![var.clone()], AdamWParams::default()).unwrap();
        fresh.load(&path, opt.steps()).unwrap();
        let m: Vec<f32> = fresh.first[0].as_tensor().to_vec1().unwrap();
        let expected: Vec<f32> = opt.first[0].as_tensor().to_vec1().unwrap();
        assert_eq!(m, expected);
        assert_eq!(fresh.steps(), 1);

        let other = Var::zeros(4, candle_core::DType::F32, &dev).unwrap();
        let mut wrong = CheckpointedAdamW::new(vec![other], AdamWParams::default()).unwrap();
        let err = wrong.load(&path, 1).unwrap_err().to_string();
        assert!(
            err.contains("first_moment.0") && err.contains("[3]"),
            "{err}"
        );
    }
}
