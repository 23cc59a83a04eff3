//! The agents' configuration defaults for reading run directories: installed into
//! [`trmrl_experiments::runs`] at startup, so that `trmrl plot` and `trmrl compare` group an
//! old run (whose `config.toml` lacks a newer key) with a new one of the same setting.

/// `table` deserialized as its agent's configuration (missing keys take their defaults) and
/// written back; `None` for files of no meta-RL agent.
pub fn complete(table: &toml::Table) -> Option<toml::Table> {
    fn typed<T: serde::de::DeserializeOwned + serde::Serialize>(
        t: toml::Table,
    ) -> Option<toml::Table> {
        let cfg: T = t.try_into().ok()?;
        toml::Table::try_from(&cfg).ok()
    }
    let mut t = table.clone();
    let algo = t.remove("algo");
    // The walker settings are the command line's, not the agent's: written out in full (or
    // dropped when they are the authors' distribution) and put back after the agent's keys.
    crate::cmd_meta::expand_family(&mut t).ok()?;
    let family = t.remove("family");
    let mut done = match algo.as_ref().and_then(|a| a.as_str()) {
        Some("trmrl" | "trmrl-ls") => typed::<trmrl_agents::trmrl::TrmrlConfig>(t),
        Some("pearl") => typed::<trmrl_agents::pearl::PearlConfig>(t),
        Some("sac-multitask" | "sac-oracle") => {
            typed::<trmrl_agents::multitask_sac::MultitaskSacConfig>(t)
        }
        Some("rl2" | "ppo") => typed::<trmrl_agents::rl2::Rl2Config>(t),
        Some("varibad") => typed::<trmrl_agents::varibad::VaribadConfig>(t),
        _ => None,
    }?;
    // A task-blind agent never reads the oracle's inputs, so their list (which gained
    // `target_speed` with the `speed` family) does not set its runs apart; nor does that
    // name set an oracle apart on a family whose target speed is fixed, where it is no input.
    if done.get("oracle").and_then(|o| o.as_bool()) == Some(false) {
        done.remove("oracle_params");
        done.remove("oracle_scale");
    }
    let speed_varies = family
        .as_ref()
        .and_then(|f| f.get("vary_speed"))
        .and_then(|v| v.as_bool())
        == Some(true);
    if !speed_varies && let Some(toml::Value::Array(kinds)) = done.get_mut("oracle_params") {
        kinds.retain(|k| k.as_str() != Some("target_speed"));
    }
    if let Some(f) = family {
        done.insert("family".into(), f);
    }
    Some(done)
}

/// Installs [`complete`] (once per process).
pub fn install() {
    trmrl_experiments::runs::set_completion(complete);
}

#[cfg(test)]
mod tests {
    use trmrl_experiments::runs;

    /// A config file without a newer key reads as that key's default, so old and new runs of
    /// one setting fall into one group; another value of the key does not.
    #[test]
    fn settings_fill_missing_keys_with_their_defaults() {
        super::install();
        let cfg = trmrl_agents::trmrl::TrmrlConfig::preset("cpu", "walker").unwrap();
        let mut new = toml::Table::try_from(&cfg).unwrap();
        new.insert("algo".into(), "trmrl".into());
        let mut old = new.clone();
        old.remove("context_window");
        old.remove("planning_actions");
        let mut other = new.clone();
        other.insert("context_window".into(), toml::Value::Integer(600));
        other.insert("seed".into(), toml::Value::Integer(9));
        let tmp = tempfile::tempdir().unwrap();
        let settings = |name: &str, t: &toml::Table| {
            let d = tmp.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(runs::CONFIG), toml::to_string(t).unwrap()).unwrap();
            runs::read_config(&d).unwrap().settings
        };
        let (a, b, c) = (
            settings("old", &old),
            settings("new", &new),
            settings("other", &other),
        );
        assert_eq!(a, b);
        assert_eq!(a.get("context_window").map(String::as_str), Some("0"));
        assert!(!a.contains_key("seed") && !a.contains_key("meta.budget"));
        let diff: Vec<_> = a.keys().filter(|k| a.get(*k) != c.get(*k)).collect();
        assert_eq!(diff, ["context_window"]);
    }

    /// The oracle's input list is no setting of the task-blind agent; it is one of the oracle
    /// where the inputs differ, and `target_speed` is an input only where it varies.
    #[test]
    fn oracle_inputs_set_only_oracle_runs_apart() {
        super::install();
        let tmp = tempfile::tempdir().unwrap();
        let settings = |name: &str, oracle: bool, params: &[&str], family: Option<&str>| {
            let cfg =
                trmrl_agents::multitask_sac::MultitaskSacConfig::preset("walker", "walker", oracle)
                    .unwrap();
            let mut t = toml::Table::try_from(&cfg).unwrap();
            t.insert("algo".into(), cfg.algo().into());
            t.insert(
                "oracle_params".into(),
                toml::Value::Array(params.iter().map(|&p| p.into()).collect()),
            );
            if let Some(preset) = family {
                let mut f = toml::Table::new();
                f.insert("preset".into(), preset.into());
                t.insert("family".into(), f.into());
            }
            let d = tmp.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join(runs::CONFIG), toml::to_string(&t).unwrap()).unwrap();
            runs::read_config(&d).unwrap().settings
        };
        let five = [
            "density",
            "friction_slide",
            "damping",
            "foot_half_length",
            "slope",
        ];
        let six = [&five[..], &["target_speed"]].concat();
        let (speed, wide) = (Some("speed"), Some("wide"));
        assert_eq!(
            settings("b5", false, &five, speed),
            settings("b6", false, &six, speed)
        );
        assert_eq!(
            settings("p5", true, &five, None),
            settings("p6", true, &six, None)
        );
        assert_eq!(
            settings("w5", true, &five, wide),
            settings("w6", true, &six, wide)
        );
        assert_ne!(
            settings("s5", true, &five, speed),
            settings("s6", true, &six, speed)
        );
        // An old wide family table, written out in full before the speed kind existed, is
        // the wide family of today.
        let mut old_wide =
            toml::Table::try_from(trmrl_walker::WalkerConfig::preset("wide").unwrap()).unwrap();
        for k in ["vary_speed", "speed_range", "n_train", "n_test"] {
            old_wide.remove(k);
        }
        old_wide.insert("preset".into(), "wide".into());
        let cfg =
            trmrl_agents::multitask_sac::MultitaskSacConfig::preset("walker", "walker", false)
                .unwrap();
        let mut t = toml::Table::try_from(&cfg).unwrap();
        t.insert("algo".into(), cfg.algo().into());
        t.insert("family".into(), old_wide.into());
        let d = tmp.path().join("old-wide");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(runs::CONFIG), toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(
            runs::read_config(&d).unwrap().settings,
            settings("w6b", false, &six, wide)
        );
    }
}
