//! `talus fly` settings: the TOML config file (link, source, calib, resolution, material, signing_key,
//! accept_unsigned, system_id, site and the persisted `[params]`), merged with what the command line
//! says (the command line wins), checked once into [`Settings`].

use crate::codec::Signing;
use crate::link::LinkSpec;
use crate::params::Params;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use talus_data::InputError;

/// What the command line gave (each `None` falls back to the config file, then a default).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub config: Option<PathBuf>,
    pub link: Option<String>,
    pub source: Option<String>,
    pub calib: Option<PathBuf>,
    pub resolution: Option<String>,
    pub material: Option<String>,
    pub signing_key: Option<PathBuf>,
    pub accept_unsigned: bool,
    pub system_id: Option<u8>,
    pub site: Option<PathBuf>,
    pub site_spool: Option<PathBuf>,
    pub monitor: bool,
}

/// Checked settings of one flight.
#[derive(Debug, Clone)]
pub struct Settings {
    pub config_path: Option<PathBuf>,
    pub link: LinkSpec,
    /// `sim:<scenario or scene.json>`, `uvc:/dev/videoN` or `video:<file>`.
    pub source: String,
    pub calib: Option<PathBuf>,
    /// Stereo capture resolution per eye (hd720 unless told).
    pub resolution: String,
    pub material: Option<String>,
    pub signing: Option<Signing>,
    /// Where signing's memory is kept across restarts (`signing_state`, default: beside the key, with
    /// `.state` appended).
    pub signing_state_file: Option<PathBuf>,
    pub system_id: u8,
    pub site: Option<PathBuf>,
    /// Where hovers the site store did not take wait on board.
    pub site_spool: Option<PathBuf>,
    pub params: Params,
}

impl Settings {
    /// Merges the command line with the config file it names; bad values are `InputError`s.
    pub fn resolve(o: Overrides) -> Result<Settings> {
        let (table, mut params) = match &o.config {
            Some(p) => load_config(p)?,
            None => (toml::Table::new(), Params::default()),
        };
        let text = |k: &str| table.get(k).and_then(|v| v.as_str()).map(str::to_string);
        let link = o
            .link
            .or_else(|| text("link"))
            .ok_or_else(|| InputError("--link is required (or link = ... in --config)".into()))?;
        let link = LinkSpec::parse(&link).map_err(InputError)?;
        if o.monitor {
            params.set("TAL_MONITOR", 1.0).map_err(anyhow::Error::msg)?;
        }
        let source = o
            .source
            .or_else(|| text("source"))
            .ok_or_else(|| InputError("--source is required (or source = ... in --config)".into()))?;
        let material = o.material.or_else(|| text("material"));
        if let Some(m) = &material
            && talus_core::Material::from_name(m).is_none()
        {
            return Err(InputError(format!("--material {m}: unknown material")).into());
        }
        let accept_unsigned =
            o.accept_unsigned || table.get("accept_unsigned").and_then(|v| v.as_bool()).unwrap_or(false);
        let key_path = o.signing_key.or_else(|| text("signing_key").map(PathBuf::from));
        let signing = match &key_path {
            Some(p) => Some(Signing::load(p, 0, accept_unsigned)?),
            None => None,
        };
        let signing_state_file = key_path.map(|k| {
            text("signing_state").map_or_else(|| PathBuf::from(format!("{}.state", k.display())), PathBuf::from)
        });
        let system_id = o
            .system_id
            .or_else(|| table.get("system_id").and_then(|v| v.as_integer()).and_then(|v| u8::try_from(v).ok()))
            .unwrap_or(1);
        Ok(Settings {
            link,
            source,
            calib: o.calib.or_else(|| text("calib").map(PathBuf::from)),
            resolution: o.resolution.or_else(|| text("resolution")).unwrap_or_else(|| "hd720".into()),
            material,
            signing,
            signing_state_file,
            system_id,
            site: o.site.or_else(|| text("site").map(PathBuf::from)),
            site_spool: o.site_spool.or_else(|| text("site_spool").map(PathBuf::from)),
            params,
            config_path: o.config,
        })
    }
}

/// Reads the `[params]` of a config file (defaults where absent).
pub fn load_config(path: &Path) -> Result<(toml::Table, Params)> {
    let bad = |w: String| anyhow::Error::from(InputError(format!("{}: {w}", path.display())));
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    let t: toml::Table = text.parse().map_err(|e| bad(format!("not valid TOML: {e}")))?;
    let params = match t.get("params") {
        Some(toml::Value::Table(p)) => Params::from_table(p).map_err(bad)?,
        Some(_) => return Err(bad("[params] must be a table".into())),
        None => Params::default(),
    };
    Ok((t, params))
}

/// Writes the persisted parameters back into the config file's `[params]` (other keys kept).
pub fn save_params(path: &Path, params: &Params) -> Result<()> {
    let mut t: toml::Table = match std::fs::read_to_string(path) {
        Ok(text) => text.parse().unwrap_or_default(),
        Err(_) => toml::Table::new(),
    };
    t.insert("params".into(), toml::Value::Table(params.to_table()));
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, toml::to_string(&t)?).with_context(|| format!("writing {}", tmp.display()))?;
    // Rename: a crash mid-write never leaves half a config.
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> (tempdir::Dir, PathBuf) {
        let d = tempdir::Dir::new();
        let p = d.0.join("talus.toml");
        std::fs::write(&p, text).unwrap();
        (d, p)
    }

    /// A scratch folder removed on drop (no dependency for one test module).
    mod tempdir {
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                use std::sync::atomic::{AtomicU32, Ordering};
                static N: AtomicU32 = AtomicU32::new(0);
                let p = std::env::temp_dir().join(format!(
                    "talus-config-{}-{}",
                    std::process::id(),
                    N.fetch_add(1, Ordering::Relaxed)
                ));
                std::fs::create_dir_all(&p).unwrap();
                Dir(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn the_command_line_wins_over_the_config_file() {
        let (_d, p) = config(
            "link = \"udpout:127.0.0.1:14540\"\nsource = \"sim:single\"\nmaterial = \"sand\"\nresolution = \"vga\"\nsystem_id = 3\n[params]\nTAL_FRAMES = 4\n",
        );
        let s = Settings::resolve(Overrides { config: Some(p.clone()), ..Overrides::default() }).unwrap();
        assert_eq!(s.link.to_string(), "udpout:127.0.0.1:14540");
        assert_eq!((s.source.as_str(), s.resolution.as_str(), s.system_id), ("sim:single", "vga", 3));
        assert_eq!(s.material.as_deref(), Some("sand"));
        assert_eq!(s.params.get("TAL_FRAMES"), 4.0);
        let s = Settings::resolve(Overrides {
            config: Some(p),
            link: Some("udpin:0.0.0.0:14550".into()),
            material: Some("gravel".into()),
            resolution: Some("hd1080".into()),
            system_id: Some(7),
            monitor: true,
            ..Overrides::default()
        })
        .unwrap();
        assert_eq!(s.link.to_string(), "udpin:0.0.0.0:14550");
        assert_eq!((s.resolution.as_str(), s.system_id), ("hd1080", 7));
        assert_eq!(s.material.as_deref(), Some("gravel"));
        assert_eq!(s.params.get("TAL_MONITOR"), 1.0);
    }

    #[test]
    fn missing_and_bad_settings_are_input_errors() {
        let cases: [(Overrides, &str); 4] = [
            (Overrides { source: Some("sim:single".into()), ..Overrides::default() }, "--link is required"),
            (Overrides { link: Some("udpin:127.0.0.1:0".into()), ..Overrides::default() }, "--source is required"),
            (
                Overrides {
                    link: Some("udpin:127.0.0.1:0".into()),
                    source: Some("sim:single".into()),
                    material: Some("cheese".into()),
                    ..Overrides::default()
                },
                "unknown material",
            ),
            (
                Overrides {
                    link: Some("udpin:127.0.0.1:0".into()),
                    source: Some("sim:single".into()),
                    signing_key: Some("/nonexistent/key".into()),
                    ..Overrides::default()
                },
                "cannot read the signing key",
            ),
        ];
        for (o, msg) in cases {
            let e = Settings::resolve(o).unwrap_err();
            assert!(e.downcast_ref::<InputError>().is_some(), "{e:#}");
            assert!(e.to_string().contains(msg), "{e:#}");
        }
        let (_d, p) = config("[params]\nTAL_SURVEY_EN = 1\n");
        let e = Settings::resolve(Overrides { config: Some(p), ..Overrides::default() }).unwrap_err();
        assert!(e.to_string().contains("TAL_SURVEY_EN cannot be set"), "{e:#}");
    }
}
