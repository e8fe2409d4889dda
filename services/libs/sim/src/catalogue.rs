//! The object catalogues, read from TOML data files. Two are embedded: `data/catalogue.toml`, the
//! Lego/Duplo-like bricks and compounds of 2-3 fused bricks the experiments are played on (the
//! default), and `data/household.toml`, household-like boxes, cans, cups, books and printed
//! packaging that a transfer pair model is trained on. [`CatalogueChoice`] names one of them or
//! a file.
//!
//! Every object is a rigid compound of cuboid parts; studs are omitted, round objects are
//! stepped compounds of cuboids.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::SimError;

/// The embedded default catalogue file.
pub const DEFAULT_CATALOGUE_TOML: &str = include_str!("../data/catalogue.toml");

/// The embedded household catalogue file.
pub const HOUSEHOLD_CATALOGUE_TOML: &str = include_str!("../data/household.toml");
/// The room-scale objects the "household-room" catalogue adds to the household ones.
pub const HOUSEHOLD_ROOM_TOML: &str = include_str!("../data/household_room.toml");

/// Parts fused into one compound object, at most: a cup is a bottom and four walls, a labelled
/// can two bands of three slabs.
pub const MAX_PARTS: usize = 6;

/// The colours an object part can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Colour {
    Red,
    Blue,
    Green,
    Yellow,
    White,
    Orange,
    Black,
    Grey,
    Brown,
    Purple,
}

impl Colour {
    pub const ALL: [Colour; 10] = [
        Colour::Red,
        Colour::Blue,
        Colour::Green,
        Colour::Yellow,
        Colour::White,
        Colour::Orange,
        Colour::Black,
        Colour::Grey,
        Colour::Brown,
        Colour::Purple,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Colour::Red => "red",
            Colour::Blue => "blue",
            Colour::Green => "green",
            Colour::Yellow => "yellow",
            Colour::White => "white",
            Colour::Orange => "orange",
            Colour::Black => "black",
            Colour::Grey => "grey",
            Colour::Brown => "brown",
            Colour::Purple => "purple",
        }
    }

    pub fn parse(name: &str) -> Option<Colour> {
        Colour::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Linear albedo in [0, 1] (before shading), roughly the plastic (or the printed card) as a
    /// Kinect v1 sees it.
    pub fn albedo(self) -> [f32; 3] {
        match self {
            Colour::Red => [0.80, 0.08, 0.08],
            Colour::Blue => [0.05, 0.25, 0.75],
            Colour::Green => [0.10, 0.60, 0.20],
            Colour::Yellow => [0.95, 0.80, 0.05],
            Colour::White => [0.92, 0.92, 0.90],
            Colour::Orange => [0.95, 0.45, 0.05],
            Colour::Black => [0.06, 0.06, 0.07],
            Colour::Grey => [0.45, 0.46, 0.48],
            Colour::Brown => [0.45, 0.28, 0.14],
            Colour::Purple => [0.42, 0.12, 0.55],
        }
    }
}

/// One cuboid of an object, in the object frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Part {
    pub half_extents: [f32; 3],
    /// Centre of the part in the object frame (the object frame is centred on the bounding box
    /// of all its parts).
    pub offset: [f32; 3],
    pub colour: Colour,
}

/// How red an object is; the object-search reward depends on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Redness {
    FullyRed,
    PartlyRed,
    NotRed,
}

/// One kind of object (a catalogue entry): a single brick or a fused compound.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectKind {
    pub name: String,
    pub parts: Vec<Part>,
}

impl ObjectKind {
    pub fn is_compound(&self) -> bool {
        self.parts.len() > 1
    }

    pub fn redness(&self) -> Redness {
        let red = self
            .parts
            .iter()
            .filter(|p| p.colour == Colour::Red)
            .count();
        if red == self.parts.len() {
            Redness::FullyRed
        } else if red > 0 {
            Redness::PartlyRed
        } else {
            Redness::NotRed
        }
    }

    /// Half extents of the axis-aligned bounding box in the object frame (centred at the origin).
    pub fn half_extents(&self) -> [f32; 3] {
        let mut h = [0.0f32; 3];
        for part in &self.parts {
            for (k, hk) in h.iter_mut().enumerate() {
                *hk = hk.max(part.offset[k].abs() + part.half_extents[k]);
            }
        }
        h
    }

    /// Volume in m^3 (parts do not overlap in a valid catalogue).
    pub fn volume(&self) -> f32 {
        self.parts
            .iter()
            .map(|p| 8.0 * p.half_extents[0] * p.half_extents[1] * p.half_extents[2])
            .sum()
    }
}

/// The object catalogue; objects in a scene refer to kinds by index.
#[derive(Clone, Debug, PartialEq)]
pub struct Catalogue {
    kinds: Vec<ObjectKind>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CatalogueFile {
    #[serde(default)]
    brick: Vec<BrickEntry>,
    #[serde(default)]
    compound: Vec<CompoundEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BrickEntry {
    name: String,
    size_mm: [f32; 3],
    colours: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CompoundEntry {
    name: String,
    parts: Vec<PartEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PartEntry {
    size_mm: [f32; 3],
    #[serde(default)]
    offset_mm: [f32; 3],
    colour: String,
}

/// Tolerance (metres) for "parts touch" and "parts overlap" checks: catalogue numbers are
/// written in millimetres with one decimal.
const CONTACT_TOLERANCE: f32 = 1e-5;

impl Catalogue {
    /// The embedded default catalogue (the bricks).
    pub fn embedded() -> Result<Catalogue, SimError> {
        Catalogue::from_toml_str(DEFAULT_CATALOGUE_TOML, "embedded catalogue")
    }

    /// The embedded household catalogue.
    pub fn household() -> Result<Catalogue, SimError> {
        Catalogue::from_toml_str(HOUSEHOLD_CATALOGUE_TOML, "embedded household catalogue")
    }

    /// The embedded household catalogue with the room-scale objects (laptops, boxes of 20-30 cm).
    pub fn household_room() -> Result<Catalogue, SimError> {
        let text = format!("{HOUSEHOLD_CATALOGUE_TOML}\n{HOUSEHOLD_ROOM_TOML}");
        Catalogue::from_toml_str(&text, "embedded household-room catalogue")
    }

    /// Load a catalogue file.
    pub fn load(path: &Path) -> Result<Catalogue, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Io {
            what: format!("catalogue {}", path.display()),
            message: e.to_string(),
        })?;
        Catalogue::from_toml_str(&text, &path.display().to_string())
    }

    /// Parse and validate a catalogue; `source` names the file in error messages.
    pub fn from_toml_str(text: &str, source: &str) -> Result<Catalogue, SimError> {
        let file: CatalogueFile = toml::from_str(text).map_err(|e| SimError::Catalogue {
            entry: source.to_string(),
            message: e.to_string(),
        })?;
        let mut kinds = Vec::new();
        for brick in &file.brick {
            let entry = format!("{source}: brick \"{}\"", brick.name);
            let half_extents = half_extents_from_mm(brick.size_mm, &entry)?;
            if brick.colours.is_empty() {
                return Err(SimError::Catalogue {
                    entry,
                    message: "lists no colours".into(),
                });
            }
            for colour_name in &brick.colours {
                let colour = parse_colour(colour_name, &entry)?;
                kinds.push(ObjectKind {
                    name: format!("{}/{}", brick.name, colour.name()),
                    parts: vec![Part {
                        half_extents,
                        offset: [0.0; 3],
                        colour,
                    }],
                });
            }
        }
        for compound in &file.compound {
            let entry = format!("{source}: compound \"{}\"", compound.name);
            if compound.parts.len() < 2 || compound.parts.len() > MAX_PARTS {
                return Err(SimError::Catalogue {
                    entry,
                    message: format!(
                        "has {} parts; a compound needs 2 to {MAX_PARTS}",
                        compound.parts.len()
                    ),
                });
            }
            let mut parts = Vec::with_capacity(compound.parts.len());
            for (i, part) in compound.parts.iter().enumerate() {
                let part_entry = format!("{entry} part {i}");
                let half_extents = half_extents_from_mm(part.size_mm, &part_entry)?;
                if !part.offset_mm.iter().all(|v| v.is_finite()) {
                    return Err(SimError::Catalogue {
                        entry: part_entry,
                        message: "offset_mm is not finite".into(),
                    });
                }
                let colour = parse_colour(&part.colour, &part_entry)?;
                parts.push(Part {
                    half_extents,
                    offset: part.offset_mm.map(|v| v * 1e-3),
                    colour,
                });
            }
            check_fused(&parts, &entry)?;
            kinds.push(ObjectKind {
                name: compound.name.clone(),
                parts,
            });
        }
        if kinds.is_empty() {
            return Err(SimError::Catalogue {
                entry: source.to_string(),
                message: "has no objects".into(),
            });
        }
        for (i, kind) in kinds.iter().enumerate() {
            if kinds[..i].iter().any(|k| k.name == kind.name) {
                return Err(SimError::Catalogue {
                    entry: format!("{source}: \"{}\"", kind.name),
                    message: "name is used twice".into(),
                });
            }
        }
        for kind in &mut kinds {
            recentre(kind);
        }
        Ok(Catalogue { kinds })
    }

    pub fn kinds(&self) -> &[ObjectKind] {
        &self.kinds
    }

    pub fn len(&self) -> usize {
        self.kinds.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kinds.is_empty()
    }

    pub fn get(&self, kind: usize) -> Option<&ObjectKind> {
        self.kinds.get(kind)
    }

    /// Index of the kind with this exact name.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.kinds.iter().position(|k| k.name == name)
    }
}

/// Which catalogue scenes are built from: an embedded one by name, or a file. In a config it is
/// one string: `"bricks"` (the default), `"household"`, `"household-room"`, or a path to a
/// catalogue TOML file (a
/// path ends in `.toml` or contains a `/`, so that a misspelt name is an error, not a missing
/// file). A relative path is relative to the working directory.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum CatalogueChoice {
    /// `data/catalogue.toml`: the toy bricks of the experiments.
    #[default]
    Bricks,
    /// `data/household.toml`: the transfer model's training objects.
    Household,
    /// `data/household.toml` and `data/household_room.toml`: the kinect model's, at room scale.
    HouseholdRoom,
    File(PathBuf),
}

impl CatalogueChoice {
    /// The names of the embedded catalogues.
    pub const NAMES: [&'static str; 3] = ["bricks", "household", "household-room"];

    /// Parse a config or command-line value; the error lists the choices.
    pub fn parse(value: &str) -> Result<CatalogueChoice, String> {
        match value {
            "bricks" => Ok(CatalogueChoice::Bricks),
            "household" => Ok(CatalogueChoice::Household),
            "household-room" => Ok(CatalogueChoice::HouseholdRoom),
            path if path.ends_with(".toml") || path.contains('/') => {
                Ok(CatalogueChoice::File(PathBuf::from(path)))
            }
            other => Err(format!(
                "unknown catalogue \"{other}\": choose {}, or a path to a catalogue file \
                 (ending in .toml or containing a /)",
                CatalogueChoice::NAMES.join(", ")
            )),
        }
    }

    /// The value as a config spells it.
    pub fn name(&self) -> String {
        match self {
            CatalogueChoice::Bricks => "bricks".into(),
            CatalogueChoice::Household => "household".into(),
            CatalogueChoice::HouseholdRoom => "household-room".into(),
            CatalogueChoice::File(path) => path.display().to_string(),
        }
    }

    pub fn is_bricks(&self) -> bool {
        *self == CatalogueChoice::Bricks
    }

    /// Load and validate the chosen catalogue.
    pub fn load(&self) -> Result<Catalogue, SimError> {
        match self {
            CatalogueChoice::Bricks => Catalogue::embedded(),
            CatalogueChoice::Household => Catalogue::household(),
            CatalogueChoice::HouseholdRoom => Catalogue::household_room(),
            CatalogueChoice::File(path) => Catalogue::load(path),
        }
    }
}

impl TryFrom<String> for CatalogueChoice {
    type Error = String;

    fn try_from(value: String) -> Result<Self, Self::Error> {
        CatalogueChoice::parse(&value)
    }
}

impl From<CatalogueChoice> for String {
    fn from(choice: CatalogueChoice) -> String {
        choice.name()
    }
}

impl std::str::FromStr for CatalogueChoice {
    type Err = String;

    fn from_str(value: &str) -> Result<Self, Self::Err> {
        CatalogueChoice::parse(value)
    }
}

fn half_extents_from_mm(size_mm: [f32; 3], entry: &str) -> Result<[f32; 3], SimError> {
    if !size_mm.iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(SimError::Catalogue {
            entry: entry.to_string(),
            message: format!("size_mm {size_mm:?} must be positive and finite"),
        });
    }
    if size_mm.iter().any(|v| *v > 500.0) {
        return Err(SimError::Catalogue {
            entry: entry.to_string(),
            message: format!("size_mm {size_mm:?} is larger than 500 mm: not a tabletop object"),
        });
    }
    Ok(size_mm.map(|v| v * 0.5e-3))
}

fn parse_colour(name: &str, entry: &str) -> Result<Colour, SimError> {
    Colour::parse(name).ok_or_else(|| SimError::Catalogue {
        entry: entry.to_string(),
        message: format!(
            "unknown colour \"{name}\" (known: {})",
            Colour::ALL.map(|c| c.name()).join(", ")
        ),
    })
}

/// Parts of a compound must be fused: no two overlap in volume, and every part touches the
/// others (the touch graph is connected).
fn check_fused(parts: &[Part], entry: &str) -> Result<(), SimError> {
    let gap = |a: &Part, b: &Part, k: usize| {
        (a.offset[k] - b.offset[k]).abs() - (a.half_extents[k] + b.half_extents[k])
    };
    for i in 0..parts.len() {
        for j in 0..i {
            if (0..3).all(|k| gap(&parts[i], &parts[j], k) < -CONTACT_TOLERANCE) {
                return Err(SimError::Catalogue {
                    entry: entry.to_string(),
                    message: format!("parts {j} and {i} overlap"),
                });
            }
        }
    }
    let touches =
        |i: usize, j: usize| (0..3).all(|k| gap(&parts[i], &parts[j], k) <= CONTACT_TOLERANCE);
    let mut reached = vec![false; parts.len()];
    reached[0] = true;
    let mut changed = true;
    while changed {
        changed = false;
        for i in 0..parts.len() {
            if !reached[i] && (0..parts.len()).any(|j| reached[j] && touches(i, j)) {
                reached[i] = true;
                changed = true;
            }
        }
    }
    if let Some(loose) = reached.iter().position(|r| !r) {
        return Err(SimError::Catalogue {
            entry: entry.to_string(),
            message: format!("part {loose} does not touch the other parts"),
        });
    }
    Ok(())
}

/// Shift the parts so that the object's bounding box is centred on the object origin.
fn recentre(kind: &mut ObjectKind) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for part in &kind.parts {
        for k in 0..3 {
            lo[k] = lo[k].min(part.offset[k] - part.half_extents[k]);
            hi[k] = hi[k].max(part.offset[k] + part.half_extents[k]);
        }
    }
    for part in &mut kind.parts {
        for k in 0..3 {
            part.offset[k] -= 0.5 * (lo[k] + hi[k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_catalogue_is_valid_and_has_both_kinds() {
        let cat = Catalogue::embedded().expect("embedded catalogue parses");
        assert!(cat.kinds().iter().any(|k| !k.is_compound()));
        assert!(
            cat.kinds()
                .iter()
                .any(|k| k.is_compound() && k.redness() == Redness::PartlyRed)
        );
        assert!(
            cat.kinds()
                .iter()
                .any(|k| k.is_compound() && k.redness() == Redness::FullyRed)
        );
        let duplo = cat
            .get(cat.find("duplo_2x4/red").expect("duplo 2x4 red exists"))
            .unwrap();
        assert_eq!(duplo.redness(), Redness::FullyRed);
        let h = duplo.half_extents();
        assert!(
            (h[0] - 0.032).abs() < 1e-6
                && (h[1] - 0.016).abs() < 1e-6
                && (h[2] - 0.0096).abs() < 1e-6
        );
        // Re-centred: the bounding box is symmetric about the origin.
        let stacked = cat
            .get(cat.find("red_duplo_2x2_on_blue_duplo_2x4").unwrap())
            .unwrap();
        let hz = stacked.half_extents()[2];
        assert!(
            (hz - 0.0192).abs() < 1e-6,
            "two 19.2 mm layers -> half height 19.2 mm, got {hz}"
        );
    }

    #[test]
    fn errors_name_the_entry() {
        // A compound entry of `parts` (size, offset, colour), in the catalogue's TOML.
        let compound = |name: &str, parts: &[([f32; 3], [f32; 3], &str)]| {
            let parts: Vec<String> = parts
                .iter()
                .map(|(size, offset, colour)| {
                    format!(
                        "{{ size_mm = {size:?}, offset_mm = {offset:?}, colour = \"{colour}\" }}"
                    )
                })
                .collect();
            format!(
                "[[compound]]\nname = \"{name}\"\nparts = [{}]\n",
                parts.join(", ")
            )
        };
        let cube = [10.0, 10.0, 10.0];
        let bad_colour = r#"
            [[brick]]
            name = "b"
            size_mm = [10.0, 10.0, 10.0]
            colours = ["pink"]
        "#;
        // Each bad entry, and what its error must mention.
        let cases = [
            (bad_colour.to_string(), ["brick \"b\"", "pink"]),
            (
                compound(
                    "c",
                    &[
                        ([10.0, 0.0, 10.0], [0.0; 3], "red"),
                        (cube, [10.0, 0.0, 0.0], "red"),
                    ],
                ),
                ["compound \"c\" part 0", "positive"],
            ),
            (
                compound("solo", &[(cube, [0.0; 3], "red")]),
                ["solo", "1 parts"],
            ),
            (
                compound(
                    "apart",
                    &[(cube, [0.0; 3], "red"), (cube, [30.0, 0.0, 0.0], "blue")],
                ),
                ["apart", "does not touch"],
            ),
        ];
        for (text, mentions) in cases {
            let err = Catalogue::from_toml_str(&text, "t.toml")
                .unwrap_err()
                .to_string();
            assert!(mentions.iter().all(|m| err.contains(m)), "{err}");
        }

        let seven = (0..=MAX_PARTS)
            .map(|i| (cube, [10.0 * i as f32, 0.0, 0.0], "red"))
            .collect::<Vec<_>>();
        let err = Catalogue::from_toml_str(&compound("long", &seven), "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("long") && err.contains("2 to 6"), "{err}");

        let unknown_field =
            "[[brick]]\nname = \"x\"\nsize_mm = [1.0, 1.0, 1.0]\ncolours = [\"red\"]\nmass = 3\n";
        assert!(Catalogue::from_toml_str(unknown_field, "t.toml").is_err());
    }

    /// Every household object loads (the loader checks that parts are sized, coloured, fused
    /// and do not overlap), and the catalogue has what both tasks' scene plans draw from.
    #[test]
    fn household_catalogue_is_valid_and_serves_both_tasks() {
        let cat = Catalogue::household().expect("household catalogue parses");
        let kinds = cat.kinds();
        let count = |pred: &dyn Fn(&ObjectKind) -> bool| kinds.iter().filter(|k| pred(k)).count();
        // Clearing draws single parts; search buries small fully red single parts first.
        assert!(count(&|k| !k.is_compound()) >= 10);
        assert!(
            count(&|k| {
                !k.is_compound()
                    && k.redness() == Redness::FullyRed
                    && k.half_extents().iter().all(|h| *h <= 0.0161)
            }) >= 2
        );
        for redness in [Redness::FullyRed, Redness::PartlyRed, Redness::NotRed] {
            assert!(count(&|k| k.redness() == redness) >= 3, "{redness:?}");
        }
        let cup = cat.get(cat.find("cup/white").expect("a cup")).unwrap();
        assert_eq!(cup.parts.len(), 5);
        // Every object fits the drop box (0.15 x 0.12 m) lying down and the workspace (0.15 m
        // high) standing up; some fit across the 40 mm gripper, some fit no way.
        let fits_gripper = |k: &ObjectKind| k.half_extents().iter().any(|h| 2.0 * h <= 0.040);
        for kind in kinds {
            let mut size = kind.half_extents().map(|h| 2.0 * h);
            size.sort_by(f32::total_cmp);
            assert!(
                size[1] < 0.12 && size[2] < 0.15,
                "{} is {size:?} m",
                kind.name
            );
            assert!(kind.volume() > 0.0);
        }
        assert!(count(&fits_gripper) >= 20);
        assert!(count(&|k| !fits_gripper(k)) >= 3);
        assert!(
            cat.find("duplo_2x2/red").is_none(),
            "no bricks in the household"
        );
    }

    #[test]
    fn catalogue_choice_names_the_embedded_ones_and_refuses_a_typo() {
        assert_eq!(CatalogueChoice::default(), CatalogueChoice::Bricks);
        for (text, choice) in [
            ("bricks", CatalogueChoice::Bricks),
            ("household", CatalogueChoice::Household),
            ("household-room", CatalogueChoice::HouseholdRoom),
            ("my.toml", CatalogueChoice::File("my.toml".into())),
            ("data/objects", CatalogueChoice::File("data/objects".into())),
        ] {
            let parsed = CatalogueChoice::parse(text).expect("a choice");
            assert_eq!(parsed, choice);
            assert_eq!(parsed.name(), text);
        }
        let err = CatalogueChoice::parse("houshold").unwrap_err();
        assert!(
            err.contains("houshold") && err.contains("bricks, household"),
            "{err}"
        );
        assert_eq!(
            CatalogueChoice::Bricks.load().unwrap(),
            Catalogue::embedded().unwrap()
        );
        assert_ne!(
            CatalogueChoice::Household.load().unwrap(),
            Catalogue::embedded().unwrap()
        );
        // The room catalogue is the household one and five objects of 20-30 cm more.
        let household = CatalogueChoice::Household.load().unwrap();
        let room = CatalogueChoice::HouseholdRoom.load().unwrap();
        assert_eq!(room.len(), household.len() + 16);
        assert!(room.find("laptop/grey").is_some() && household.find("laptop/grey").is_none());
        let missing = CatalogueChoice::File("/nonexistent/objects.toml".into()).load();
        assert!(matches!(missing, Err(SimError::Io { .. })));
    }
}
