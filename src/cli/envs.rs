//! `dojo envs`: the environments with their spaces and parameters.

use anyhow::Context;
use dojo_envs::{ActionSpace, BoxSpace, EnvSpec};

/// Prints every registered environment, as a table or as JSON.
pub fn run(json: bool) -> anyhow::Result<()> {
    let mut out = Vec::new();
    for entry in dojo_envs::ENVS {
        let spec = dojo_envs::spec(entry.id, &dojo_envs::Params::new())
            .with_context(|| format!("building {}", entry.id))?;
        if json {
            out.push(serde_json::json!({
                "id": entry.id,
                "summary": entry.summary,
                "spec": spec,
                "params": entry.params,
            }));
            continue;
        }
        println!("{}  {}\n  {}", entry.id, describe(&spec), entry.summary);
        for p in entry.params {
            println!("    {:<20} {:<28} {}", p.name, p.kind.allowed(), p.doc);
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

/// The spaces and time limit in words: "observation 3 values, action 1 value, time limit 200
/// steps".
fn describe(spec: &EnvSpec) -> String {
    let limit = match spec.max_episode_steps {
        Some(n) => format!("time limit {n} steps"),
        None => "no time limit".to_owned(),
    };
    format!(
        "observation {}, action {}, {limit}",
        values(&spec.observation_space),
        actions(&spec.action_space)
    )
}

/// "1 value" for a box, "one of 4" for a discrete space.
fn actions(space: &ActionSpace) -> String {
    match space {
        ActionSpace::Box(b) => values(b),
        ActionSpace::Discrete(d) => format!("one of {}", d.n),
    }
}

/// "3 values", "1 value", "2x4 values".
fn values(space: &BoxSpace) -> String {
    let dims: Vec<String> = space.shape.iter().map(usize::to_string).collect();
    let unit = if space.dim() == 1 { "value" } else { "values" };
    format!("{} {unit}", dims.join("x"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaces_and_limits_read_as_words() {
        let mut spec = dojo_envs::spec("Pendulum-v1", &dojo_envs::Params::new()).unwrap();
        assert_eq!(
            describe(&spec),
            "observation 3 values, action 1 value, time limit 200 steps"
        );
        let discrete = dojo_envs::spec("LunarLander-v3", &dojo_envs::Params::new()).unwrap();
        assert_eq!(
            describe(&discrete),
            "observation 8 values, action one of 4, time limit 1000 steps"
        );
        spec.max_episode_steps = None;
        assert!(
            describe(&spec).ends_with(", no time limit"),
            "{}",
            describe(&spec)
        );
    }
}
