//! Built-in angles of repose and loose bulk densities for common bulk materials (typical values;
//! measure yours when it matters).
//!
//! Densities are mid-range loose bulk densities from engineering tables of bulk materials (sand dry
//! 1.5-1.6 t/m3, wet 1.9-2.0; gravel 1.5-1.7; crushed stone 1.4-1.6; topsoil 1.2-1.4; coal 0.8-0.9;
//! rock salt 1.1-1.3; wood chips and mulch 0.25-0.4; iron ore 2.2-2.6). They vary by about 10 % with
//! moisture and grading, which is the uncertainty a tonnage from this table carries.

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
    RockSalt,
    Topsoil,
    WoodChips,
}

/// Every material, in the order of the table.
pub const ALL: [Material; 14] = [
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
    Material::RockSalt,
    Material::Topsoil,
    Material::WoodChips,
];

/// Relative 1-sigma of a table density (moisture and grading).
pub const DENSITY_REL_SIGMA: f32 = 0.10;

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
            Material::RockSalt => 32.0,
            Material::Topsoil => 35.0,
            Material::WoodChips => 45.0,
        }
    }

    /// Typical loose bulk density, tonnes per cubic metre (see the module's sources).
    pub fn density_t_m3(self) -> f32 {
        match self {
            Material::DrySand | Material::MasonSand => 1.55,
            Material::WetSand => 1.95,
            Material::Gravel => 1.6,
            Material::SandyGravel => 1.8,
            Material::CrushedStone => 1.5,
            Material::Granite => 1.6,
            Material::Coal => 0.85,
            Material::Lignite => 0.72,
            Material::IronOre => 2.4,
            Material::CopperOre => 2.2,
            Material::RockSalt => 1.2,
            Material::Topsoil => 1.3,
            Material::WoodChips => 0.33,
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
            Material::RockSalt => "salt",
            Material::Topsoil => "topsoil",
            Material::WoodChips => "wood-chips",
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
        if eq(name, "rock-salt") {
            return Some(Material::RockSalt);
        }
        if eq(name, "mulch") {
            return Some(Material::WoodChips);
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
            assert!(m.density_t_m3() > 0.2 && m.density_t_m3() < 3.0);
        }
        assert_eq!(Material::from_name("Mason Sand"), Some(Material::MasonSand));
        assert_eq!(Material::from_name("IRON_ORE"), Some(Material::IronOre));
        assert_eq!(Material::from_name("cheese"), None);
    }
}
