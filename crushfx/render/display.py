"""Can a GGUI window be opened here? An X server that answers and a Vulkan device, asked through libX11 and
libvulkan directly, before Taichi is initialised (the window's GGUI would otherwise fail deep inside Taichi)."""

import ctypes
import ctypes.util
import os


class _VkInstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.c_void_p), ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.c_void_p), ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.c_void_p)]


def display_problem() -> str | None:
    """None when a GGUI window can be opened (an X server answers and Vulkan has a device), else a one-line
    reason. Checked through libX11 and libvulkan directly, before Taichi is initialised."""
    display = os.environ.get("DISPLAY")
    if not display:
        return "no display (DISPLAY is not set)"
    name = ctypes.util.find_library("X11")
    if name is None:
        return "no display: libX11 is not installed"
    x11 = ctypes.CDLL(name)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        return f"no display: cannot connect to the X server at DISPLAY={display}"
    x11.XCloseDisplay(handle)
    return _vulkan_problem()


def _vulkan_problem() -> str | None:
    try:
        vk = ctypes.CDLL("libvulkan.so.1")
    except OSError:
        return "no Vulkan driver: libvulkan.so.1 is not installed (apt-get install libvulkan1 mesa-vulkan-drivers)"
    instance = ctypes.c_void_p()
    info = _VkInstanceCreateInfo(sType=1)  # VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO
    vk.vkCreateInstance.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    if vk.vkCreateInstance(ctypes.byref(info), None, ctypes.byref(instance)) != 0:
        return "no Vulkan driver: vkCreateInstance failed (apt-get install mesa-vulkan-drivers)"
    count = ctypes.c_uint32(0)
    vk.vkEnumeratePhysicalDevices.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None)
    vk.vkDestroyInstance.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    vk.vkDestroyInstance(instance, None)
    if count.value == 0:
        return "no Vulkan driver: no Vulkan device found (apt-get install mesa-vulkan-drivers)"
    return None
