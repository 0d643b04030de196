//! `doggy-rt default-config`: the built-in configuration, whole or one value of it — what
//! scripts read instead of parsing the file themselves.

use anyhow::{bail, Result};
use doggy_app::config::DEFAULT_CONFIG;

/// `doggy-rt default-config` arguments.
#[derive(clap::Args)]
pub struct Args {
    /// Print only this value, by its dotted key (`schedule.pd.core`, `safety.damping_kd`):
    /// a string bare, anything else as TOML.
    #[arg(long, value_name = "KEY")]
    get: Option<String>,
}

/// `doggy-rt default-config`.
pub fn run(args: Args) -> Result<()> {
    let Some(key) = args.get else {
        print!("{DEFAULT_CONFIG}");
        return Ok(());
    };
    println!("{}", get(DEFAULT_CONFIG, &key)?);
    Ok(())
}

/// The value at dotted `key` of the TOML `text`.
fn get(text: &str, key: &str) -> Result<String> {
    let mut value: toml::Value = toml::from_str(text)?;
    for (depth, part) in key.split('.').enumerate() {
        let Some(next) = value.get(part) else {
            let at = key.split('.').take(depth).collect::<Vec<_>>().join(".");
            let keys: Vec<String> = match value.as_table() {
                Some(t) => t.keys().cloned().collect(),
                None => Vec::new(),
            };
            if keys.is_empty() {
                bail!("the built-in configuration has no key `{key}` (`{at}` is a value)");
            }
            bail!(
                "the built-in configuration has no key `{key}`; under `{}` there are: {}",
                if at.is_empty() { "the top level" } else { &at },
                keys.join(", ")
            );
        };
        value = next.clone();
    }
    Ok(match value {
        toml::Value::String(s) => s,
        toml::Value::Table(t) => toml::to_string(&t)?.trim_end().to_string(),
        other => other.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_come_out_as_scripts_need_them() {
        let core: usize = get(DEFAULT_CONFIG, "schedule.pd.core")
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(
            core,
            doggy_app::config::RuntimeConfig::default_config().schedule["pd"].core
        );
        assert_eq!(get(DEFAULT_CONFIG, "schedule.pd.rate_hz").unwrap(), "500");
        let table = get(DEFAULT_CONFIG, "schedule.policy").unwrap();
        assert!(table.contains("rate_hz = 50"), "{table}");
    }

    #[test]
    fn an_unknown_key_lists_what_there_is() {
        let e = get(DEFAULT_CONFIG, "schedule.pdd.core")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no key `schedule.pdd.core`"), "{e}");
        assert!(e.contains("policy"), "{e}");
        let e = get(DEFAULT_CONFIG, "schedule.pd.core.x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("is a value"), "{e}");
    }
}
