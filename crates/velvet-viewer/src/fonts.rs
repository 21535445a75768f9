//! The interface fonts (Ubuntu Light for text, Hack for numbers and code, egui's icons).

use std::sync::Arc;

use egui::{FontData, FontDefinitions, FontFamily, FontTweak};

/// The font set the viewer installs into its egui context.
pub fn definitions() -> FontDefinitions {
    let mut defs = FontDefinitions::empty();
    let mut add = |name: &str, data: FontData| {
        defs.font_data.insert(name.to_string(), Arc::new(data));
    };
    add("Hack", FontData::from_static(epaint_default_fonts::HACK_REGULAR));
    add("Ubuntu-Light", FontData::from_static(epaint_default_fonts::UBUNTU_LIGHT));
    add(
        "egui-icons",
        FontData::from_static(epaint_default_fonts::EGUI_ICONS)
            .tweak(FontTweak { scale: 0.9, ..Default::default() }),
    );
    let family = |names: &[&str]| names.iter().map(|n| n.to_string()).collect::<Vec<_>>();
    defs.families.insert(FontFamily::Proportional, family(&["Ubuntu-Light", "egui-icons"]));
    defs.families.insert(FontFamily::Monospace, family(&["Hack", "Ubuntu-Light", "egui-icons"]));
    defs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_character_the_interface_uses_has_a_glyph() {
        let ctx = egui::Context::default();
        ctx.set_fonts(definitions());
        // A missing glyph panics instead of drawing a box.
        ctx.set_missing_glyph_policy(egui::MissingGlyphPolicy::Panic);
        let text = "Velvet 0123456789 W/sr ° µ \u{2026} \u{2014} äöü ×";
        let mut sizes = Vec::new();
        let _ = ctx.run_ui(egui::RawInput::default(), |ui| {
            for font in [egui::FontId::proportional(14.0), egui::FontId::monospace(14.0)] {
                let galley = ui.painter().layout_no_wrap(text.into(), font, egui::Color32::WHITE);
                sizes.push(galley.size().x);
            }
        });
        assert_eq!(sizes.len(), 2);
        assert!(sizes.iter().all(|&w| w > 100.0), "{sizes:?}");
    }
}
