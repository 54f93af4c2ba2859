//! `profile show`: a profile as the pipeline sees it, every default filled in.

use anyhow::{Context, Result};

use crate::{Selection, exit, profile};

pub fn show(selection: &Selection, json: bool) -> Result<u8> {
    let (resolved, source) = profile::load(&selection.profile, &selection.set)?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&resolved)?);
        return Ok(exit::OK);
    }
    let mut table = toml::Table::try_from(&resolved).context("writing the profile as TOML")?;
    // A scene named in the profile stays a name (the file it names is shipped and hashed); an
    // inline one is written out, and one left out stays out (the task's shipped scene).
    let inline = resolved.layout_source.starts_with("inline");
    if let Some(env) = table.get_mut("rollout").and_then(|r| r.get_mut("env")).and_then(|e| e.as_table_mut()) {
        match (&resolved.layout_written, inline) {
            (Some(name), _) => {
                env.insert("layout".into(), name.clone());
            }
            (None, false) => {
                env.remove("layout");
            }
            (None, true) => {}
        }
    }
    let text = toml::to_string(&table).context("writing the profile as TOML")?;
    outln!(
        "# profile {source}{}: every field, defaults included (layout: {})\n",
        profile::with_sets(&resolved.overrides),
        resolved.layout_source
    );
    out!("{text}");
    Ok(exit::OK)
}
