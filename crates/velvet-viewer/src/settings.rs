//! What the viewer remembers between runs: window size, the last scenes, which panels are open.
//! Stored as JSON in `$XDG_CONFIG_HOME/velvet/viewer.json` (else `~/.config/velvet/viewer.json`),
//! written atomically; a file that cannot be parsed is reported and ignored.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Result, ViewerError};
use crate::fsutil::write_atomic;

/// Scenes remembered in the File menu.
pub const MAX_RECENT: usize = 8;

/// Which panels are shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Panels {
    /// All of the interface (menu bar, panels, gizmos); off shows the image alone.
    pub ui: bool,
    pub camera: bool,
    pub lights: bool,
    pub rendering: bool,
    pub materials: bool,
    pub edit: bool,
    pub compare: bool,
    pub statistics: bool,
}

impl Default for Panels {
    fn default() -> Self {
        Panels {
            ui: true,
            camera: false,
            lights: true,
            rendering: true,
            materials: true,
            edit: false,
            compare: false,
            statistics: true,
        }
    }
}

/// The remembered settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ViewerSettings {
    /// Inner window size, physical pixels.
    pub window_size: [u32; 2],
    /// The scene shown last (a file path or a built-in scene name).
    pub last_scene: Option<String>,
    /// Recently opened scenes, most recent first (at most [`MAX_RECENT`]).
    pub recent_scenes: Vec<String>,
    /// Panel visibility.
    pub panels: Panels,
}

impl Default for ViewerSettings {
    fn default() -> Self {
        ViewerSettings {
            window_size: [1280, 800],
            last_scene: None,
            recent_scenes: Vec::new(),
            panels: Panels::default(),
        }
    }
}

/// The settings file: `$XDG_CONFIG_HOME/velvet/viewer.json`, else `~/.config/velvet/viewer.json`;
/// `None` when neither variable is set.
pub fn default_path() -> Option<PathBuf> {
    path_from_env(|k| std::env::var_os(k))
}

fn path_from_env(get: impl Fn(&str) -> Option<std::ffi::OsString>) -> Option<PathBuf> {
    let var = |k: &str| get(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    let base = var("XDG_CONFIG_HOME").or_else(|| var("HOME").map(|h| h.join(".config")))?;
    Some(base.join("velvet").join("viewer.json"))
}

impl ViewerSettings {
    /// Reads `path`: `Ok(None)` when it does not exist.
    ///
    /// # Errors
    /// [`ViewerError::File`] when it cannot be read or is not valid settings JSON (the message
    /// has the line and column).
    pub fn load(path: &Path) -> Result<Option<ViewerSettings>> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ViewerError::file(path, e)),
        };
        let mut s: ViewerSettings = serde_json::from_str(&text)
            .map_err(|e| ViewerError::file(path, format!("not valid viewer settings: {e}")))?;
        s.window_size = s.window_size.map(|v| v.clamp(64, 16384));
        s.recent_scenes.truncate(MAX_RECENT);
        Ok(Some(s))
    }

    /// Reads `path`, falling back to the defaults; a file that cannot be used is described in
    /// the returned warning (and left alone until the next save replaces it).
    pub fn load_or_default(path: &Path) -> (ViewerSettings, Option<String>) {
        match Self::load(path) {
            Ok(s) => (s.unwrap_or_default(), None),
            Err(e) => (ViewerSettings::default(), Some(format!("ignoring settings: {e}"))),
        }
    }

    /// Writes the settings to `path` atomically.
    ///
    /// # Errors
    /// [`ViewerError::File`] on a write failure.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut json = serde_json::to_string_pretty(self)
            .map_err(|e| ViewerError::file(path, format!("cannot encode settings: {e}")))?;
        json.push('\n');
        write_atomic(path, json.as_bytes())
    }

    /// Records `scene` as the last one shown and the most recent.
    pub fn remember_scene(&mut self, scene: &str) {
        self.last_scene = Some(scene.to_string());
        self.recent_scenes.retain(|s| s != scene);
        self.recent_scenes.insert(0, scene.to_string());
        self.recent_scenes.truncate(MAX_RECENT);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("velvet").join("viewer.json");
        assert_eq!(ViewerSettings::load(&p).unwrap(), None);
        let mut s = ViewerSettings { window_size: [640, 480], ..Default::default() };
        s.panels.lights = false;
        for i in 0..12 {
            s.remember_scene(&format!("scene{i}.toml"));
        }
        s.remember_scene("scene5.toml");
        assert_eq!(s.recent_scenes.len(), MAX_RECENT);
        assert_eq!(s.recent_scenes[0], "scene5.toml");
        assert_eq!(s.recent_scenes.iter().filter(|r| *r == "scene5.toml").count(), 1);
        s.save(&p).unwrap();
        assert_eq!(ViewerSettings::load(&p).unwrap(), Some(s));
    }

    #[test]
    fn corrupt_file_is_reported_and_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("viewer.json");
        std::fs::write(&p, "{ \"window_size\": [640, ").unwrap();
        let err = ViewerSettings::load(&p).unwrap_err().to_string();
        assert!(err.contains("viewer.json") && err.contains("line 1"), "{err}");
        let (s, warning) = ViewerSettings::load_or_default(&p);
        assert_eq!(s, ViewerSettings::default());
        assert!(warning.unwrap().contains("viewer.json"));
        // The file is left as it was until a save replaces it.
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "{ \"window_size\": [640, ");
        // Wrong types are errors too; unknown keys from other versions are not.
        std::fs::write(&p, r#"{ "window_size": "big" }"#).unwrap();
        assert!(ViewerSettings::load(&p).is_err());
        std::fs::write(&p, r#"{ "window_size": [10, 900], "future_key": 1 }"#).unwrap();
        assert_eq!(ViewerSettings::load(&p).unwrap().unwrap().window_size, [64, 900]);
    }

    #[test]
    fn default_path_follows_xdg_then_home() {
        let env = |xdg: Option<&str>, home: Option<&str>| {
            path_from_env(move |k| match k {
                "XDG_CONFIG_HOME" => xdg.map(Into::into),
                "HOME" => home.map(Into::into),
                _ => None,
            })
        };
        assert_eq!(env(Some("/x"), Some("/h")), Some(PathBuf::from("/x/velvet/viewer.json")));
        assert_eq!(env(Some(""), Some("/h")), Some(PathBuf::from("/h/.config/velvet/viewer.json")));
        assert_eq!(env(None, Some("/h")), Some(PathBuf::from("/h/.config/velvet/viewer.json")));
        assert_eq!(env(None, None), None);
    }
}
