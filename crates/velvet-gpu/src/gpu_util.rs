//! Small wgpu helpers shared by the renderer and the evaluation kernel.

use wgpu::util::DeviceExt;

use crate::error::{GpuError, Result};
use crate::heap::{Heap, HeapSplit};
use crate::layout::HEAP_BINDINGS;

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

/// A compute pipeline from WGSL source with the heap's pipeline constants.
pub(crate) fn compute_pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    entry: &str,
    layouts: &[&wgpu::BindGroupLayout],
    split: Option<HeapSplit>,
) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    let opts: Vec<Option<&wgpu::BindGroupLayout>> = layouts.iter().map(|l| Some(*l)).collect();
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &opts,
        immediate_size: 0,
    });
    let constants: Vec<(&str, f64)> = match split {
        Some(s) => vec![("HEAP_SHIFT", s.shift as f64), ("HEAP_SLICES", s.slices as f64)],
        None => Vec::new(),
    };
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
