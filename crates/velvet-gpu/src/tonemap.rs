//! Display transform, the CPU twin of `tonemap.wgsl`: exposure, Khronos PBR Neutral, sRGB.

/// Tone-mapping operator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ToneMap {
    /// Khronos PBR Neutral (the product-colour choice: keeps base colours up to 0.8 as they are).
    #[default]
    PbrNeutral,
    /// Clamp to [0, 1].
    Clamp,
}

impl ToneMap {
    /// The shader's mode number.
    pub fn mode(self) -> u32 {
        match self {
            ToneMap::PbrNeutral => 0,
            ToneMap::Clamp => 1,
        }
    }
}

/// Khronos PBR Neutral tone mapper (Khronos 3D Commerce working group, 2024).
pub fn pbr_neutral(c: [f32; 3]) -> [f32; 3] {
    const START: f32 = 0.8 - 0.04;
    const DESAT: f32 = 0.15;
    let x = c[0].min(c[1]).min(c[2]);
    let offset = if x < 0.08 { x - 6.25 * x * x } else { 0.04 };
    let col = c.map(|v| v - offset);
    let peak = col[0].max(col[1]).max(col[2]);
    if peak < START {
        return col;
    }
    let d = 1.0 - START;
    let new_peak = 1.0 - d * d / (peak + d - START);
    let col = col.map(|v| v * (new_peak / peak));
    let g = 1.0 - 1.0 / (DESAT * (peak - new_peak) + 1.0);
    col.map(|v| v + (new_peak - v) * g)
}

/// sRGB encoding of a linear value in [0, 1] (clamped).
pub fn srgb_encode(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 { x * 12.92 } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 }
}

/// Display colour (sRGB in [0, 1]) of linear radiance `lin` at linear `exposure`.
pub fn display_rgb(lin: [f32; 3], exposure: f32, op: ToneMap) -> [f32; 3] {
    let l = lin.map(|v| v.max(0.0) * exposure);
    let m = match op {
        ToneMap::PbrNeutral => pbr_neutral(l),
        ToneMap::Clamp => l.map(|v| v.clamp(0.0, 1.0)),
    };
    m.map(srgb_encode)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neutral_keeps_base_colours_and_compresses_highlights() {
        // Below the knee, with min channel >= 0.08, the operator only subtracts 0.04.
        let c = pbr_neutral([0.5, 0.3, 0.2]);
        for (a, b) in c.iter().zip([0.46, 0.26, 0.16]) {
            assert!((a - b).abs() < 1e-6);
        }
        // Very bright white approaches 1 and never exceeds it.
        let w = pbr_neutral([1e4; 3]);
        assert!(w.iter().all(|&v| v > 0.99 && v <= 1.0), "{w:?}");
        // Monotone along grey.
        let mut prev = -1.0;
        for i in 0..200 {
            let v = pbr_neutral([i as f32 * 0.05; 3])[0];
            assert!(v >= prev);
            prev = v;
        }
    }

    #[test]
    fn srgb_matches_the_standard() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
        assert!((srgb_encode(0.5) - 0.735_357).abs() < 1e-5);
        assert!((srgb_encode(0.002) - 0.025_84).abs() < 1e-5);
    }
}
