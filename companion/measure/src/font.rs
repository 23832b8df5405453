//! The one typeface of every picture: DejaVu Sans, embedded in the binary and registered with
//! plotters once, so reports and plots draw real text on any machine, with no system fonts.

use plotters::style::{FontFamily, FontStyle, register_font};
use std::sync::OnceLock;

/// The family name pictures ask plotters for.
pub const FAMILY: &str = "talus-sans";

/// DejaVu Sans 2.37 (licence: `assets/LICENSE-DejaVu.txt`).
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font (once per process) and names its family; an error only if the
/// embedded bytes do not parse, which the tests rule out.
pub fn family() -> anyhow::Result<FontFamily<'static>> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok());
    anyhow::ensure!(ok, "the embedded font does not parse");
    Ok(FontFamily::Name(FAMILY))
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    /// The embedded font parses and puts ink on a page: "12.5 m³" leaves dark pixels on white.
    #[test]
    fn the_embedded_font_parses_and_draws() {
        let fam = family().unwrap();
        let (w, h) = (200u32, 40u32);
        let mut px = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut px, (w, h)).into_drawing_area();
            let style = TextStyle::from((fam, 24.0).into_font()).color(&BLACK);
            root.draw_text("12.5 m³", &style, (4, 8)).unwrap();
            let (tw, th) = root.estimate_text_size("12.5 m³", &style).unwrap();
            assert!(tw > 60 && th > 10, "text of {tw} x {th} px");
            root.present().unwrap();
        }
        let dark = px.chunks(3).filter(|p| p[0] < 100).count();
        assert!(dark > 150, "only {dark} dark pixels");
    }
}
