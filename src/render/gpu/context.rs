//! The adapter, device and queue: which backend is probed, and keeping the probe quiet on
//! a machine without a desktop session.

use super::*;

/// Keeps the GPU probe silent on a machine with no desktop session: Mesa's device-selection
/// layer connects to a Wayland display while the adapters are listed, and without one it prints
/// "error: XDG_RUNTIME_DIR is invalid" once per listing, although nothing is wrong and it then
/// keeps the loader's order anyway. So where no session is set and the user has not chosen
/// (neither `NODEVICE_SELECT` nor the layer's own `MESA_VK_DEVICE_SELECT`), the layer is
/// switched off (`NODEVICE_SELECT=1`, Mesa's own switch).
///
/// # Safety
/// Changes the process environment: call it before any other thread starts.
pub unsafe fn quiet_headless_probe() {
    let unset = |name: &str| std::env::var_os(name).is_none_or(|v| v.is_empty());
    if unset("XDG_RUNTIME_DIR") && unset("NODEVICE_SELECT") && unset("MESA_VK_DEVICE_SELECT") {
        // SAFETY: the caller guarantees no other thread is running.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

/// The adapter, device and queue the GPU path runs on.
pub struct GpuContext {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) info: wgpu::AdapterInfo,
    pub(super) max_texture: u32,
    /// The adapter can time passes on the GPU (timestamp queries).
    pub(super) timestamps: bool,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl GpuContext {
    /// The first adapter of the backends `WGPU_BACKEND` names (default: Vulkan, then GL),
    /// preferring a real GPU to a software one.
    pub fn new() -> Result<GpuContext> {
        // Vulkan alone first: probing GL as well costs time and prints EGL noise on headless
        // machines; GL only when no Vulkan adapter exists.
        let choices = match wgpu::Backends::from_env() {
            Some(b) => vec![b],
            None => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
        };
        let mut last = None;
        let mut found = None;
        for backends in choices {
            let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
                backends,
                ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
            });
            match pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                ..Default::default()
            })) {
                Ok(a) => {
                    found = Some(a);
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        let adapter = found.ok_or_else(|| {
            anyhow!(
                "no GPU adapter found ({}); on a machine without a GPU install Mesa's lavapipe \
                 (apt packages libvulkan1 mesa-vulkan-drivers), or use --device cpu",
                last.map(|e| e.to_string()).unwrap_or_default()
            )
        })?;
        let info = adapter.get_info();
        let limits = wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits());
        let max_texture = limits.max_texture_dimension_2d;
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("avatar"),
            required_limits: limits,
            required_features: if timestamps {
                wgpu::Features::TIMESTAMP_QUERY
            } else {
                wgpu::Features::empty()
            },
            ..Default::default()
        }))
        .with_context(|| format!("cannot open the GPU {}", info.name))?;
        Ok(GpuContext {
            device,
            queue,
            info,
            max_texture,
            timestamps,
        })
    }

    /// "name (backend, device type)" for logs and summaries.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.backend, self.info.device_type
        )
    }

    /// Whether the adapter is a software rasteriser (lavapipe, llvmpipe): timings mean little.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }
}
