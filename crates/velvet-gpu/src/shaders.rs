//! The WGSL sources. WGSL has no includes: each pipeline's module is the concatenation of the
//! files it needs, in dependency order.

use crate::layout::FrameTile;

/// Heap bindings and the material table.
pub const HEAP: &str = include_str!("shaders/heap.wgsl");
/// The seven lobe models.
pub const LOBES: &str = include_str!("shaders/lobes.wgsl");
/// Direction interpolation weights.
pub const INTERP: &str = include_str!("shaders/interp.wgsl");
/// SPMM and raw BTF evaluation.
pub const SPMM: &str = include_str!("shaders/spmm.wgsl");
/// BVH traversal.
pub const TRACE: &str = include_str!("shaders/trace.wgsl");
/// The frame kernel.
pub const FRAME: &str = include_str!("shaders/frame.wgsl");
/// Tone mapping.
pub const TONEMAP: &str = include_str!("shaders/tonemap.wgsl");
/// The evaluation kernel of the GPU-versus-CPU tests.
pub const SPMM_EVAL: &str = include_str!("shaders/spmm_eval.wgsl");

/// The traversal test kernel.
pub const TRACE_TEST: &str = include_str!("shaders/trace_test.wgsl");

/// The traversal test pipeline's module (entry point `trace_test_main`).
pub fn trace_test_module() -> String {
    [TRACE, TRACE_TEST].join("\n")
}

/// The frame pipeline's module (entry point `trace_frame`).
pub fn frame_module() -> String {
    frame_module_for(FrameTile::DEFAULT)
}

/// The frame pipeline's module with workgroups of `tile` (`TILE_W`, `TILE_H` and the
/// workgroup size written in).
pub fn frame_module_for(tile: FrameTile) -> String {
    let frame = FRAME
        .replacen("const TILE_W: u32 = 16u;", &format!("const TILE_W: u32 = {}u;", tile.width), 1)
        .replacen("const TILE_H: u32 = 8u;", &format!("const TILE_H: u32 = {}u;", tile.height), 1)
        .replacen(
            "@compute @workgroup_size(128)\nfn trace_frame",
            &format!("@compute @workgroup_size({})\nfn trace_frame", tile.invocations()),
            1,
        );
    [HEAP, LOBES, INTERP, SPMM, TRACE, &frame].join("\n")
}

/// The tone-mapping pipeline's module (entry point `tonemap`).
pub fn tonemap_module() -> String {
    TONEMAP.to_string()
}

/// The evaluation pipeline's module (entry point `spmm_eval_main`).
pub fn eval_module() -> String {
    [HEAP, LOBES, INTERP, SPMM, SPMM_EVAL].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::*;
    use naga::valid::{Capabilities, ValidationFlags, Validator};

    fn parse(src: &str) -> naga::Module {
        let module = naga::front::wgsl::parse_str(src).unwrap_or_else(|e| {
            panic!("WGSL parse error:\n{}", e.emit_to_string(src));
        });
        Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("WGSL validation error:\n{}", e.emit_to_string(src)));
        module
    }

    #[test]
    fn the_frame_workgroup_is_one_tile_of_whole_warps() {
        for (w, h) in [(16, 8), (8, 8), (8, 4), (32, 4), (16, 16), (32, 32)] {
            let tile = FrameTile::new(w, h).unwrap();
            let module = parse(&frame_module_for(tile));
            let ep = module.entry_points.iter().find(|e| e.name == "trace_frame").unwrap();
            assert_eq!(ep.workgroup_size, [w * h, 1, 1], "{w}x{h}");
            let src = frame_module_for(tile);
            assert!(src.contains(&format!("const TILE_W: u32 = {w}u;")), "{w}x{h}");
            assert!(src.contains(&format!("const TILE_H: u32 = {h}u;")), "{w}x{h}");
        }
    }

    #[test]
    fn every_module_parses_and_validates() {
        parse(&frame_module());
        parse(&tonemap_module());
        parse(&eval_module());
        parse(&trace_test_module());
    }

    /// Member (name, offset) pairs and the size of WGSL struct `name`.
    fn wgsl_struct(module: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
        let (_, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no WGSL struct {name}"));
        match &ty.inner {
            naga::TypeInner::Struct { members, span } => (
                members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset)).collect(),
                *span,
            ),
            _ => panic!("{name} is not a struct"),
        }
    }

    macro_rules! check_layout {
        ($module:expr, $wgsl:literal, $rust:ty, [$($field:ident => $member:literal),* $(,)?]) => {{
            let (members, size) = wgsl_struct($module, $wgsl);
            assert_eq!(size as usize, std::mem::size_of::<$rust>(), "size of {}", $wgsl);
            let mut checked = 0;
            $(
                let off = members.iter().find(|(n, _)| n == $member)
                    .unwrap_or_else(|| panic!("{} has no member {}", $wgsl, $member)).1;
                assert_eq!(off as usize, std::mem::offset_of!($rust, $field),
                    "{}.{} offset", $wgsl, $member);
                checked += 1;
            )*
            assert_eq!(checked, members.len(), "{}: every WGSL member is checked", $wgsl);
        }};
    }

    #[test]
    fn rust_mirrors_match_the_wgsl_structs() {
        let frame = parse(&frame_module());
        check_layout!(&frame, "Material", GpuMaterial, [
            kind => "kind", flags => "flags", width => "width", height => "height",
            albedo => "albedo", f0 => "f0", mirror => "mirror", rot_sin => "rot_sin",
            n_views => "n_views", n_lights => "n_lights", components => "components",
            max_lobes => "max_lobes", clusters => "clusters", counts => "counts",
            indices => "indices", weights => "weights", coeffs => "coeffs",
            dict_offsets => "dict_offsets", dict => "dict", basis => "basis",
            view_table => "view_table", light_table => "light_table", btf => "btf",
            scales => "scales", _pad0 => "pad0", _pad1 => "pad1", _pad2 => "pad2",
        ]);
        check_layout!(&frame, "RayCounters", GpuRayCounters, [
            primary => "primary", shadow => "shadow", ao => "ao", specular => "specular",
            spmm_evals => "spmm_evals", btf_evals => "btf_evals", hits => "hits", _pad0 => "pad0",
        ]);
        check_layout!(&frame, "Light", GpuLight, [position => "position", intensity => "intensity"]);
        check_layout!(&frame, "FrameUniform", GpuFrame, [
            origin => "origin", forward => "forward", right => "right", up => "up",
            ambient => "ambient", width => "width", height => "height",
            frame_index => "frame_index", light_count => "light_count",
            specular_depth => "specular_depth", flags => "flags", components => "components",
            node_count => "node_count", seed => "seed", tint_r => "tint_r", tint_g => "tint_g",
            tint_b => "tint_b",
        ]);
        use velvet_scene::{GpuBvhNode, GpuTriangle, GpuVertex};
        check_layout!(&frame, "Triangle", GpuTriangle, [
            p0 => "p0", p1 => "p1", p2 => "p2", v0 => "v0", v1 => "v1", v2 => "v2",
            material => "material",
        ]);
        check_layout!(&frame, "Vertex", GpuVertex, [
            normal => "normal", tangent => "tangent", uv => "uv", uv_scale => "uv_scale",
            _pad0 => "pad0",
        ]);
        check_layout!(&frame, "BvhNode", GpuBvhNode, [
            a_min => "a_min", a_max => "a_max", b_min => "b_min", b_max => "b_max",
        ]);
        let tm = parse(&tonemap_module());
        check_layout!(&tm, "TonemapUniform", GpuTonemap, [
            width => "width", height => "height", mode => "mode", _pad0 => "pad0",
            exposure => "exposure", _pad1 => "pad1", _pad2 => "pad2", _pad3 => "pad3",
        ]);
        let eval = parse(&eval_module());
        check_layout!(&eval, "EvalQuery", GpuEvalQuery, [wi => "wi", wo => "wo"]);
        let tt = parse(&trace_test_module());
        check_layout!(&tt, "TestRay", GpuTestRay, [origin => "origin", dir => "dir"]);
    }

    /// Constants written in both languages agree.
    #[test]
    fn shared_constants_agree() {
        let find = |src: &str, name: &str| -> String {
            let line = src
                .lines()
                .find(|l| l.starts_with(&format!("const {name}:")))
                .unwrap_or_else(|| panic!("no const {name}"));
            line.split('=').nth(1).unwrap().trim().trim_end_matches(';').to_string()
        };
        let u = |s: String| -> u32 {
            let s = s.trim_end_matches('u');
            if let Some(h) = s.strip_prefix("0x") {
                u32::from_str_radix(h, 16).unwrap()
            } else {
                s.parse().unwrap()
            }
        };
        assert_eq!(u(find(SPMM, "ALL_COMPONENTS")), ALL_COMPONENTS);
        assert_eq!(u(find(HEAP, "MAT_BASIS_F16")), MAT_BASIS_F16);
        assert_eq!(u(find(HEAP, "MAT_RESIDUAL_OFF")), MAT_RESIDUAL_OFF);
        assert_eq!(u(find(HEAP, "MAT_BASIS_SNORM8")), MAT_BASIS_SNORM8);
        assert_eq!(u(find(HEAP, "KIND_SPMM")), MaterialKindId::Spmm as u32);
        assert_eq!(u(find(HEAP, "KIND_BTF")), MaterialKindId::Btf as u32);
        assert_eq!(u(find(HEAP, "KIND_LAMBERT")), MaterialKindId::Lambert as u32);
        assert_eq!(u(find(HEAP, "KIND_GGX")), MaterialKindId::Ggx as u32);
        assert_eq!(u(find(HEAP, "KIND_MIRROR")), MaterialKindId::Mirror as u32);
        assert_eq!(u(find(FRAME, "FRAME_AO")), FRAME_AO);
        assert_eq!(u(find(FRAME, "FRAME_JITTER")), FRAME_JITTER);
        assert_eq!(u(find(FRAME, "TILE_W")), FrameTile::DEFAULT.width);
        assert_eq!(u(find(FRAME, "TILE_H")), FrameTile::DEFAULT.height);
        assert_eq!(u(find(TRACE, "BVH_MAX_DEPTH")), velvet_scene::BVH_MAX_DEPTH as u32);
        let f = |s: String| -> f32 { s.parse().unwrap() };
        assert_eq!(f(find(LOBES, "COS_EPSILON")), velvet_brdf::lobe::COS_EPSILON);
        assert_eq!(f(find(TRACE, "DET_EPS")), velvet_scene::bvh::DET_EPS);
    }
}
