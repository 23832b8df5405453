//! Built-in angles of repose for common bulk materials (typical values; measure yours when it matters).

/// A bulk material with a known typical angle of repose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[allow(missing_docs)]
pub enum Material {
    DrySand,
    MasonSand,
    WetSand,
    Gravel,
    SandyGravel,
    CrushedStone,
    Granite,
    Coal,
    Lignite,
    IronOre,
    CopperOre,
}

/// Every material, in the order of the table.
pub const ALL: [Material; 11] = [
    Material::DrySand,
    Material::MasonSand,
    Material::WetSand,
    Material::Gravel,
    Material::SandyGravel,
    Material::CrushedStone,
    Material::Granite,
    Material::Coal,
    Material::Lignite,
    Material::IronOre,
    Material::CopperOre,
];

impl Material {
    /// Typical angle of repose, degrees (mid-range of the published spans).
    pub fn repose_deg(self) -> f32 {
        match self {
            Material::DrySand => 32.0,
            Material::MasonSand => 34.0,
            Material::WetSand => 45.0,
            Material::Gravel => 37.0,
            Material::SandyGravel => 27.5,
            Material::CrushedStone => 45.0,
            Material::Granite => 37.5,
            Material::Coal => 35.0,
            Material::Lignite => 38.0,
            Material::IronOre => 37.5,
            Material::CopperOre => 37.0,
        }
    }

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Material::DrySand => "dry-sand",
            Material::MasonSand => "sand",
            Material::WetSand => "wet-sand",
            Material::Gravel => "gravel",
            Material::SandyGravel => "sandy-gravel",
            Material::CrushedStone => "crushed-stone",
            Material::Granite => "granite",
            Material::Coal => "coal",
            Material::Lignite => "lignite",
            Material::IronOre => "iron-ore",
            Material::CopperOre => "copper-ore",
        }
    }

    /// Looks a material up by name, ignoring ASCII case and treating `_` and ` ` like `-`
    /// ("Mason sand", "mason_sand" and "sand" all work).
    pub fn from_name(name: &str) -> Option<Material> {
        let eq = |a: &str, b: &str| {
            a.len() == b.len()
                && a.bytes().zip(b.bytes()).all(|(x, y)| {
                    let n = |c: u8| if c == b'_' || c == b' ' { b'-' } else { c.to_ascii_lowercase() };
                    n(x) == n(y)
                })
        };
        if eq(name, "mason-sand") {
            return Some(Material::MasonSand);
        }
        if eq(name, "anthracite") {
            return Some(Material::Coal);
        }
        ALL.iter().copied().find(|m| eq(name, m.name()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for m in ALL {
            assert_eq!(Material::from_name(m.name()), Some(m));
            assert!(m.repose_deg() > 20.0 && m.repose_deg() < 50.0);
        }
        assert_eq!(Material::from_name("Mason Sand"), Some(Material::MasonSand));
        assert_eq!(Material::from_name("IRON_ORE"), Some(Material::IronOre));
        assert_eq!(Material::from_name("cheese"), None);
    }
}
