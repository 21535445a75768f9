//! Adapter and device setup.

use crate::error::{GpuError, Result};

/// How to pick and configure the device.
#[derive(Clone, Debug, Default)]
pub struct ContextOptions {
    /// Use the first adapter whose name contains this (case-insensitive); `None` picks the
    /// best (discrete, integrated, virtual, then CPU).
    pub adapter: Option<String>,
    /// Caps the storage binding size used to split the material heap (tests force small
    /// values to exercise the split); `None` uses the device limit.
    pub max_binding_bytes: Option<u64>,
}

/// The message for a machine with no usable adapter.
pub const NO_ADAPTER_HELP: &str = "no GPU adapter found: Velvet needs Vulkan, Metal or DirectX 12. \
On Debian or Ubuntu without a GPU driver, install the Mesa CPU driver (lavapipe): \
`sudo apt-get install -y mesa-vulkan-drivers`; on other systems install your GPU vendor's driver";

/// A device and its queue, with what was learnt about the adapter.
#[derive(Clone, Debug)]
pub struct GpuContext {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    /// Name, driver and type of the adapter.
    pub info: wgpu::AdapterInfo,
    /// The limits the device was created with (the adapter's own).
    pub limits: wgpu::Limits,
    /// Whether GPU timestamps can be written around passes.
    pub timestamps: bool,
    max_binding_override: Option<u64>,
}

fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// The adapters wgpu can see on this machine (name, backend, type, driver).
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

impl GpuContext {
    /// Picks an adapter and creates a device with the adapter's full limits and, where
    /// available, timestamp queries.
    ///
    /// # Errors
    /// [`GpuError::NoAdapter`] (with installation advice) when none is found or none matches
    /// `opts.adapter`; [`GpuError::Device`] when device creation fails.
    pub fn new(opts: &ContextOptions) -> Result<GpuContext> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        Self::with_instance(instance, opts)
    }

    /// As [`GpuContext::new`] on an existing instance (the viewer's, which owns a surface).
    pub fn with_instance(instance: wgpu::Instance, opts: &ContextOptions) -> Result<GpuContext> {
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        if adapters.is_empty() {
            return Err(GpuError::NoAdapter(NO_ADAPTER_HELP.into()));
        }
        let adapter = match &opts.adapter {
            Some(want) => {
                let w = want.to_lowercase();
                let names: Vec<String> =
                    adapters.iter().map(|a| format!("`{}`", a.get_info().name)).collect();
                adapters
                    .into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&w))
                    .ok_or_else(|| {
                        GpuError::NoAdapter(format!(
                            "no adapter name contains `{want}`; available: {}",
                            names.join(", ")
                        ))
                    })?
            }
            None => adapters
                .into_iter()
                .min_by_key(|a| rank(a.get_info().device_type))
                .expect("adapters is not empty"),
        };
        Self::from_adapter(instance, adapter, opts)
    }

    /// Creates the device on `adapter`.
    pub fn from_adapter(
        instance: wgpu::Instance,
        adapter: wgpu::Adapter,
        opts: &ContextOptions,
    ) -> Result<GpuContext> {
        let info = adapter.get_info();
        let limits = adapter.limits();
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let mut features = wgpu::Features::empty();
        if timestamps {
            features |= wgpu::Features::TIMESTAMP_QUERY;
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("velvet"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(format!("{} ({:?}): {e}", info.name, info.backend)))?;
        Ok(GpuContext {
            instance,
            adapter,
            device,
            queue,
            info,
            limits,
            timestamps,
            max_binding_override: opts.max_binding_bytes,
        })
    }

    /// Largest storage binding the heap is split for, bytes.
    pub fn max_binding_bytes(&self) -> u64 {
        let device = self.limits.max_storage_buffer_binding_size;
        let device = device.min(self.limits.max_buffer_size);
        self.max_binding_override.map_or(device, |o| o.min(device))
    }

    /// One line describing the adapter: name, backend, type and driver.
    pub fn describe(&self) -> String {
        let i = &self.info;
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            i.name, i.backend, i.device_type, i.driver, i.driver_info
        )
    }
}

/// For tests: a context with `opts`, or `None` (after printing why) on a machine with no
/// usable adapter. When the environment variable `CI` is set a missing adapter panics instead,
/// so a GPU test never skips silently in CI.
///
/// # Panics
/// Under `CI`, when no adapter is usable.
pub fn context_or_skip(opts: &ContextOptions) -> Option<GpuContext> {
    match GpuContext::new(opts) {
        Ok(c) => Some(c),
        Err(e) if std::env::var_os("CI").is_some() => {
            panic!("CI is set and no GPU adapter is usable: {e}")
        }
        Err(e) => {
            eprintln!("skipping GPU test: {e}");
            None
        }
    }
}
