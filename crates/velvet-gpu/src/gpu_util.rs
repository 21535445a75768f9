//! Small wgpu helpers shared by the renderer and the evaluation kernel.

use wgpu::util::DeviceExt;

use crate::error::{GpuError, Result};
use crate::heap::{Heap, HeapSplit};
use crate::layout::{
    BasisFormat, GpuMaterial, HEAP_BINDINGS, MAT_RESIDUAL_SCALAR, MaterialKindId, SHARED_COEFFS,
};

/// A storage-buffer layout entry for compute.
pub(crate) fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// A uniform-buffer layout entry for compute.
pub(crate) fn uniform_entry(binding: u32, dynamic: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: dynamic,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Layout of bind group 0 (heap slices, material table, the first slice as 16-byte words), as
/// `heap.wgsl` declares it.
pub(crate) fn heap_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let entries: Vec<_> = (0..=HEAP_BINDINGS as u32 + 1).map(|b| storage_entry(b, true)).collect();
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("velvet heap"),
        entries: &entries,
    })
}

/// Bind group 0 over `heap` and the material table buffer.
pub(crate) fn heap_bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    heap: &Heap,
    materials: &wgpu::Buffer,
) -> wgpu::BindGroup {
    let mut entries: Vec<wgpu::BindGroupEntry<'_>> = heap
        .buffers()
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
        .collect();
    entries.push(wgpu::BindGroupEntry {
        binding: HEAP_BINDINGS as u32,
        resource: materials.as_entire_binding(),
    });
    entries.push(wgpu::BindGroupEntry {
        binding: HEAP_BINDINGS as u32 + 1,
        resource: heap.buffers()[0].as_entire_binding(),
    });
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("velvet heap"),
        layout,
        entries: &entries,
    })
}

/// The `BASIS_FORMATS` bit of the scalar residual layout (`spmm.wgsl`).
pub const SCALAR_LAYOUT_BIT: u32 = 8;

/// The pipeline constants of a kernel that reads the material heap (`heap.wgsl`): the heap's
/// split, and which material kinds, residual basis formats and residual paths the packed
/// materials use. The driver compiles only the code they need, so a scene does not pay (in
/// registers, hence occupancy) for paths none of its materials take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Specialization {
    pub split: HeapSplit,
    /// `MATERIAL_KINDS`: bit `1 << kind` for each [`crate::layout::MaterialKindId`] present.
    pub kinds: u32,
    /// `BASIS_FORMATS`: bit 1 f16, 2 f32, 4 snorm8, for each SPMM residual basis format present,
    /// and [`SCALAR_LAYOUT_BIT`] where some SPMM has scalar components.
    pub basis_formats: u32,
    /// `WIDE_COMPONENTS`: some SPMM with RGB components has more than [`SHARED_COEFFS`].
    pub wide_components: bool,
    /// `SCALAR_COMPONENTS`: the most components of an SPMM with scalar components (0 where
    /// there is none).
    pub scalar_components: u32,
    /// `PAIR_LIGHTS` of the frame kernel (`frame.wgsl`; `None` for the other kernels): shade
    /// the incoming directions two at a time.
    pub pair_lights: Option<bool>,
    /// `FOLD_LIGHTS` of the frame kernel (with `pair_lights`; `None` for the other kernels):
    /// the lights and the ambient light share a colour, so an SPMM's scalar residual is summed
    /// over a hit's directions before its colours weight it.
    pub fold_lights: Option<bool>,
    /// `AO_PICK` of the frame kernel (`None` for the other kernels): the ambient-occlusion
    /// direction's SPMM residual reads one light-side corner picked at random
    /// ([`crate::AoTaps::Three`] with AO on); off, the pick is compiled out.
    pub ao_pick: Option<bool>,
}

impl Specialization {
    /// Just the paths `materials` take.
    pub fn of(materials: &[GpuMaterial], split: HeapSplit) -> Specialization {
        let mut s = Specialization {
            split,
            kinds: 0,
            basis_formats: 0,
            wide_components: false,
            scalar_components: 0,
            pair_lights: None,
            fold_lights: None,
            ao_pick: None,
        };
        for m in materials {
            s.kinds |= 1 << m.kind.min(31);
            if m.kind == MaterialKindId::Spmm as u32 {
                s.basis_formats |= BasisFormat::of_flags(m.flags).specialization_bit();
                if m.flags & MAT_RESIDUAL_SCALAR != 0 {
                    s.basis_formats |= SCALAR_LAYOUT_BIT;
                    s.scalar_components = s.scalar_components.max(m.components);
                } else {
                    s.wide_components |= m.components > SHARED_COEFFS;
                }
            }
        }
        s
    }

    fn constants(&self) -> Vec<(&'static str, f64)> {
        let mut c = vec![
            ("HEAP_SHIFT", self.split.shift as f64),
            ("HEAP_SLICES", self.split.slices as f64),
            ("MATERIAL_KINDS", self.kinds as f64),
            ("BASIS_FORMATS", self.basis_formats as f64),
            ("WIDE_COMPONENTS", if self.wide_components { 1.0 } else { 0.0 }),
            ("SCALAR_COMPONENTS", self.scalar_components as f64),
        ];
        if let Some(pair) = self.pair_lights {
            c.push(("PAIR_LIGHTS", if pair { 1.0 } else { 0.0 }));
        }
        if let Some(fold) = self.fold_lights {
            c.push(("FOLD_LIGHTS", if fold { 1.0 } else { 0.0 }));
        }
        if let Some(pick) = self.ao_pick {
            c.push(("AO_PICK", if pick { 1.0 } else { 0.0 }));
        }
        c
    }
}

/// A compute pipeline from WGSL source; `spec` gives the heap's pipeline constants (None for
/// a kernel without the heap).
///
/// The module is created with every runtime check wgpu makes but one: naga's loop bounding,
/// which adds a 64-bit iteration counter to every loop (so that a driver may not assume an
/// endless loop unreachable). Our kernels have no endless loop: the `for` loops run to bounds
/// that are counts, the two BVH traversal loops (`trace.wgsl`) visit each child of each node at
/// most once (a node's inner children have higher indices, `velvet_scene::bvh`), and the frame
/// kernel's light loop (`frame.wgsl`) clears a bit of a mask each turn until none is left.
#[allow(unsafe_code)]
pub(crate) fn compute_pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    entry: &str,
    layouts: &[&wgpu::BindGroupLayout],
    spec: Option<Specialization>,
) -> wgpu::ComputePipeline {
    let checks = wgpu::ShaderRuntimeChecks {
        force_loop_bounding: false,
        ..wgpu::ShaderRuntimeChecks::checked()
    };
    // SAFETY: the only check turned off is loop bounding, and no loop of our shaders is
    // endless (above); bounds, division and the other checks stay on.
    let module = unsafe {
        device.create_shader_module_trusted(
            wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            },
            checks,
        )
    };
    let opts: Vec<Option<&wgpu::BindGroupLayout>> = layouts.iter().map(|l| Some(*l)).collect();
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &opts,
        immediate_size: 0,
    });
    let constants: Vec<(&str, f64)> = spec.map(|s| s.constants()).unwrap_or_default();
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: Some(&layout),
        module: &module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants: &constants,
            zero_initialize_workgroup_memory: false,
        },
        cache: None,
    })
}

/// A storage buffer holding `data`. An empty slice uploads 256 zero bytes: a binding of a
/// runtime-sized array must hold at least one element of any of our structs.
pub(crate) fn storage_buffer(device: &wgpu::Device, label: &str, data: &[u8]) -> wgpu::Buffer {
    let zero = [0u8; 256];
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: if data.is_empty() { &zero } else { data },
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    })
}

/// Copies `src` into a fresh mappable buffer and reads it back (blocking).
pub(crate) fn read_buffer(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    src: &wgpu::Buffer,
    size: u64,
) -> Result<Vec<u8>> {
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("velvet readback"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    enc.copy_buffer_to_buffer(src, 0, &staging, 0, size);
    queue.submit([enc.finish()]);
    map_read(device, &staging)
}

/// Maps a MAP_READ buffer, returns a copy of its bytes and unmaps it (blocking).
///
/// # Errors
/// On a device failure or when the buffer cannot be mapped.
pub fn map_read(device: &wgpu::Device, buffer: &wgpu::Buffer) -> Result<Vec<u8>> {
    let slice = buffer.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))?;
    rx.recv()
        .map_err(|_| GpuError::Device("buffer mapping was dropped".into()))?
        .map_err(|e| GpuError::Device(format!("mapping a buffer: {e}")))?;
    let out = slice
        .get_mapped_range()
        .map_err(|e| GpuError::Device(format!("reading a mapped buffer: {e}")))?
        .to_vec();
    buffer.unmap();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{MAT_BASIS_F16, MAT_BASIS_SNORM8};

    fn mat(kind: MaterialKindId, flags: u32, components: u32) -> GpuMaterial {
        GpuMaterial { kind: kind as u32, flags, components, ..Default::default() }
    }

    #[test]
    fn specialization_names_what_the_materials_use() {
        let split = HeapSplit { shift: 28, slices: 1 };
        let lambert = [mat(MaterialKindId::Lambert, 0, 0)];
        let s = Specialization::of(&lambert, split);
        assert_eq!((s.kinds, s.basis_formats, s.wide_components), (1, 0, false));
        let mixed = [
            mat(MaterialKindId::Lambert, 0, 0),
            mat(MaterialKindId::Spmm, MAT_BASIS_F16, 5),
            mat(MaterialKindId::Spmm, MAT_BASIS_SNORM8, SHARED_COEFFS),
            mat(MaterialKindId::Btf, 0, 0),
        ];
        let s = Specialization::of(&mixed, split);
        assert_eq!(s.kinds, 1 | 1 << 3 | 1 << 4);
        assert_eq!((s.basis_formats, s.wide_components), (1 | 4, false));
        assert_eq!(s.scalar_components, 0, "no scalar components");
        let scalar = MAT_BASIS_SNORM8 | MAT_RESIDUAL_SCALAR;
        let scalars = [
            mat(MaterialKindId::Spmm, scalar, 13),
            mat(MaterialKindId::Spmm, scalar, 18),
            mat(MaterialKindId::Spmm, MAT_BASIS_F16, 30),
        ];
        let s = Specialization::of(&scalars, split);
        assert_eq!(s.basis_formats, 1 | 4 | SCALAR_LAYOUT_BIT);
        assert_eq!(s.scalar_components, 18, "the most of a scalar model, not of an RGB one");
        let wide = [mat(MaterialKindId::Spmm, 0, SHARED_COEFFS + 1)];
        let s = Specialization::of(&wide, split);
        assert_eq!((s.basis_formats, s.wide_components), (2, true));
        // Every constant set is an override `heap.wgsl` declares.
        for (name, _) in s.constants() {
            let decl = format!("override {name}:");
            assert!(crate::shaders::HEAP.contains(&decl), "heap.wgsl lacks `{decl}`");
        }
    }
}
