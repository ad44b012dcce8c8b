//! DDPG: Deep Deterministic Policy Gradient (Lillicrap et al., 2016, "Continuous control with
//! deep reinforcement learning"), the handbook's chapter 6.
//!
//! DDPG is TD3 with one critic, no policy delay and no target-policy smoothing, so it runs on
//! [`super::td3`]'s code; this file holds only its defaults and presets. The handbook's errata
//! do not apply: the critic target uses the target actor on the *next* states, the actor has its
//! own learning rate (the shared `learning_rate`, as SB3), and OU noise is reset every episode.

use serde::{Deserialize, Serialize};

use super::hyper::{self, Config, HyperParams, Schedule, Validator};
use super::noise::NoiseType;
use super::td3::{CHANGEABLE, SHAPING, Td3, Td3Config, visit_td3, zoo_preset};
use super::{LearnError, LearnerSpec};

/// DDPG hyperparameters: TD3's fields with Stable-Baselines3's DDPG defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DdpgConfig(pub Td3Config);

impl Default for DdpgConfig {
    fn default() -> Self {
        Self(Td3Config {
            learning_rate: Schedule::Constant(1e-3),
            policy_delay: 1,
            target_policy_noise: 0.0,
            n_critics: 1,
            noise_type: NoiseType::None,
            ..Td3Config::default()
        })
    }
}

impl Config for DdpgConfig {
    const ALGO: &'static str = "ddpg";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    const SHAPING: &'static [&'static str] = SHAPING;

    fn preset(env_id: &str) -> HyperParams {
        zoo_preset(env_id)
    }

    fn visit(&self, v: &mut Validator<'_>) {
        visit_td3(&self.0, v);
    }

    fn precision_mut(&mut self) -> &mut crate::nn::Precision {
        &mut self.0.precision
    }
}

/// A DDPG learner: TD3's learner with DDPG's configuration.
pub fn build(spec: LearnerSpec) -> Result<Td3, LearnError> {
    let DdpgConfig(config) = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
    Td3::with_config(spec, config)
}
