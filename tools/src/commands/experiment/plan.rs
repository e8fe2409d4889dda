//! What an experiment plays: its methods on its scenes (every method on every scene: a paired
//! design), the shard of the scenes this host plays, and the manifest that pins what an
//! experiment directory was started with.

use crate::commands::run::episode::scene_seed;
use jumble_types::messages::PolicyKind;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

/// Every `count`-th scene, starting at scene `index` (0-based): `--shard K/N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Most shards an experiment may be split into (a report lists the missing ones).
    pub const MAX_COUNT: u32 = 65_536;

    /// `K/N` with `0 <= K < N <= MAX_COUNT`.
    pub fn parse(text: &str) -> Result<Shard, String> {
        let bad = || {
            format!(
                "{text:?}: a shard is K/N, shard K (0-based) of N, with 0 <= K < N <= {}",
                Shard::MAX_COUNT
            )
        };
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let index: u32 = k.trim().parse().map_err(|_| bad())?;
        let count: u32 = n.trim().parse().map_err(|_| bad())?;
        let shard = Shard { index, count };
        shard.check().map_err(|_| bad())?;
        Ok(shard)
    }

    /// `0 <= index < count <= MAX_COUNT` (what [`Self::parse`] accepts; a manifest's shard is
    /// checked too).
    pub fn check(&self) -> Result<(), String> {
        if self.count == 0 || self.index >= self.count || self.count > Shard::MAX_COUNT {
            return Err(format!(
                "shard {}/{} is not K/N with 0 <= K < N <= {}",
                self.index,
                self.count,
                Shard::MAX_COUNT
            ));
        }
        Ok(())
    }

    pub fn plays(&self, scene: u32) -> bool {
        scene % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// One episode of the experiment: `method` on scene `scene`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Unit {
    pub scene: u32,
    pub scene_seed: u64,
    pub method: PolicyKind,
}

/// The units of `scenes` scenes (the shard's) for `methods`, method by method: a job changes
/// its method (restarts its processes) only when one method's scenes are all taken.
pub fn units(methods: &[PolicyKind], scenes: u32, seed: u64, shard: Shard) -> Vec<Unit> {
    methods
        .iter()
        .flat_map(|&method| {
            (0..scenes)
                .filter(|&k| shard.plays(k))
                .map(move |scene| Unit {
                    scene,
                    scene_seed: scene_seed(seed, scene),
                    method,
                })
        })
        .collect()
}

/// A file the results depend on, by content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pinned {
    pub path: String,
    pub sha256: String,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `manifest.json`: what produced the results in the directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    /// The command line that started (or last resumed) the experiment.
    pub command: Vec<String>,
    pub task: String,
    pub perception: String,
    /// What decided the grasps: `physics` or `model` (`[sim] world`); absent, physics, in
    /// manifests written before the model world existed.
    #[serde(default = "physics_world")]
    pub world: String,
    pub methods: Vec<String>,
    pub scenes: u32,
    pub seed: u64,
    pub shard: Shard,
    /// The effective configuration every method's processes read, apart from the method
    /// itself (`config.toml` in the directory), and its hash.
    pub config: Pinned,
    /// The model files the perception loads.
    pub models: BTreeMap<String, Pinned>,
    /// The commit the binary was built from.
    pub git_revision: String,
}

fn physics_world() -> String {
    jumble_sim::WorldKind::Physics.name().into()
}

pub const MANIFEST_FORMAT: &str = "jumble-experiment";
pub const MANIFEST_VERSION: u32 = 1;

impl Manifest {
    /// Why results made under `other` cannot be counted with results made under `self` (the
    /// same code, configuration, models, task, perception and scene seeds), or `None`.
    pub fn incompatibility(&self, other: &Manifest) -> Option<String> {
        let differs = |what: &str, a: &dyn fmt::Debug, b: &dyn fmt::Debug| {
            Some(format!("{what} differs: {a:?} here, {b:?} there"))
        };
        if self.format != other.format || self.version != other.version {
            return differs(
                "the manifest format",
                &(&self.format, self.version),
                &(&other.format, other.version),
            );
        }
        if self.task != other.task {
            return differs("the task", &self.task, &other.task);
        }
        if self.perception != other.perception {
            return differs("the perception", &self.perception, &other.perception);
        }
        if self.world != other.world {
            return differs("the world", &self.world, &other.world);
        }
        if self.seed != other.seed {
            return differs("the seed", &self.seed, &other.seed);
        }
        if self.config.sha256 != other.config.sha256 {
            return differs(
                "the effective configuration (sha256)",
                &self.config.sha256,
                &other.config.sha256,
            );
        }
        if self.models != other.models {
            return differs("the model files", &self.models, &other.models);
        }
        if self.git_revision != other.git_revision {
            return differs(
                "the git revision of the binary",
                &self.git_revision,
                &other.git_revision,
            );
        }
        None
    }

    pub fn read(path: &Path) -> anyhow::Result<Manifest> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        manifest
            .shard
            .check()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(manifest)
    }

    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)?;
        jumble_types::fs::write_atomically(path, text.as_bytes())
            .map_err(|e| anyhow::anyhow!("write {}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_scenes() {
        for n in 1..5 {
            let mut seen = vec![0; 23];
            for k in 0..n {
                let shard = Shard::parse(&format!("{k}/{n}")).expect("valid");
                for (scene, count) in seen.iter_mut().enumerate() {
                    *count += u32::from(shard.plays(scene as u32));
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "{n} shards: {seen:?}");
        }
    }

    #[test]
    fn bad_shards_say_what_a_shard_is() {
        for bad in ["3/2", "2/2", "0/0", "1", "a/b", "-1/2", "1/2/3"] {
            let err = Shard::parse(bad).expect_err(bad);
            assert!(err.contains("0 <= K < N"), "{bad}: {err}");
        }
        assert_eq!(Shard::parse(" 1 / 3"), Ok(Shard { index: 1, count: 3 }));
    }

    #[test]
    fn units_pair_every_method_with_the_same_scenes() {
        let methods = [PolicyKind::BestSegmentation, PolicyKind::Pomdp];
        let all = units(&methods, 5, 3, Shard::WHOLE);
        assert_eq!(all.len(), 10);
        let seeds = |m| {
            all.iter()
                .filter(|u| u.method == m)
                .map(|u| (u.scene, u.scene_seed))
                .collect::<Vec<_>>()
        };
        assert_eq!(seeds(methods[0]), seeds(methods[1]));
        assert_eq!(all[0].scene_seed, scene_seed(3, 0));
        let half = units(&methods, 5, 3, Shard { index: 1, count: 2 });
        assert_eq!(
            half.iter().map(|u| u.scene).collect::<Vec<_>>(),
            [1, 3, 1, 3]
        );
    }

    fn manifest() -> Manifest {
        Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            command: vec!["jumble".into(), "experiment".into()],
            task: "clearing".into(),
            perception: "learned".into(),
            world: "physics".into(),
            methods: vec!["pomdp".into()],
            scenes: 10,
            seed: 3,
            shard: Shard::WHOLE,
            config: Pinned {
                path: "config.toml".into(),
                sha256: sha256_hex(b"a"),
            },
            models: BTreeMap::new(),
            git_revision: "abc".into(),
        }
    }

    #[test]
    fn only_what_changes_the_results_makes_manifests_incompatible() {
        let a = manifest();
        let mut b = a.clone();
        b.command.push("--jobs".into());
        b.scenes = 20;
        b.methods.push("maximum-utility".into());
        b.shard = Shard { index: 1, count: 2 };
        assert_eq!(a.incompatibility(&b), None);
        let mut c = a.clone();
        c.config.sha256 = sha256_hex(b"b");
        let why = a.incompatibility(&c).expect("another config");
        assert!(why.contains("effective configuration"), "{why}");
        let mut d = a.clone();
        d.seed = 4;
        assert!(a.incompatibility(&d).is_some());
    }
}
