"""Errors that name the problem: bad scenes, unsupported plugins, bad input."""

#: Mitsuba's C++ class names -> the plugin names a scene file uses, so that every refusal names
#: what the user wrote (``gaussian``, not ``GaussianFilter``).
XML_PLUGIN_NAMES = {
    # BSDFs
    "SmoothDiffuse": "diffuse", "SmoothConductor": "conductor", "RoughConductor": "roughconductor",
    "SmoothDielectric": "dielectric", "RoughDielectric": "roughdielectric", "ThinDielectric": "thindielectric",
    "SmoothPlastic": "plastic", "RoughPlastic": "roughplastic", "TwoSidedBRDF": "twosided", "TwoSided": "twosided",
    "Null": "null", "BumpMap": "bumpmap", "NormalMap": "normalmap", "BlendBSDF": "blendbsdf", "MaskBSDF": "mask",
    "Principled": "principled", "PrincipledThin": "principledthin", "PolarizedPlastic": "pplastic",
    "Hair": "hair", "MeasuredBSDF": "measured", "MeasuredPolarized": "measured_polarized",
    # Emitters
    "AreaLight": "area", "PointLight": "point", "SpotLight": "spot", "DirectionalEmitter": "directional",
    "ConstantBackgroundEmitter": "constant", "EnvironmentMapEmitter": "envmap", "ProjectorLight": "projector",
    "DirectionalArea": "directionalarea",
    # Shapes
    "Sphere": "sphere", "Disk": "disk", "Cylinder": "cylinder", "Rectangle": "rectangle", "Cube": "cube",
    "OBJMesh": "obj", "PLYMesh": "ply", "SerializedMesh": "serialized", "Instance": "instance",
    "ShapeGroup": "shapegroup", "BSplineCurve": "bsplinecurve", "LinearCurve": "linearcurve", "SDFGrid": "sdfgrid",
    # Films, filters, sensors
    "HDRFilm": "hdrfilm", "SpecFilm": "specfilm", "BoxFilter": "box", "GaussianFilter": "gaussian",
    "TentFilter": "tent", "MitchellNetravaliFilter": "mitchell", "CatmullRomFilter": "catmullrom",
    "LanczosSincFilter": "lanczos", "PerspectiveCamera": "perspective", "ThinLensCamera": "thinlens",
    "OrthographicCamera": "orthographic", "IrradianceMeter": "irradiancemeter", "RadianceMeter": "radiancemeter",
    # Media, textures
    "HomogeneousMedium": "homogeneous", "HeterogeneousMedium": "heterogeneous", "BitmapTexture": "bitmap",
    "Checkerboard": "checkerboard", "IrregularSpectrum": "irregular", "RegularSpectrum": "regular",
    "BlackBodySpectrum": "blackbody", "D65Spectrum": "d65", "UniformSpectrum": "uniform",
    "SRGBReflectanceSpectrum": "srgb", "SRGBEmitterSpectrum": "srgb",
}

#: Spectrum plugins that Mitsuba's RGB variants load but cannot evaluate (their ``eval`` is not
#: implemented there, so ``llvm_ad_rgb`` fails to render them): the RGB core refuses them likewise.
RGB_UNRENDERABLE_SPECTRA = ("irregular", "regular", "blackbody")


def rgb_spectrum_detail(param: str, plugin: str) -> str:
    """Why parameter ``param`` given as spectrum ``plugin`` cannot be rendered in RGB, and what can."""
    return (f"parameter {param!r} is a {plugin!r} spectrum, which Mitsuba's RGB variants cannot evaluate "
            f"(llvm_ad_rgb fails on it too): give it as <rgb>, <spectrum value=\"...\"> (uniform or "
            f"\"wavelength:value, ...\" pairs) or d65, or render with the spectral methods")


def xml_plugin_name(name: str) -> str:
    """The plugin name a scene file uses for Mitsuba class ``name`` (unchanged if already one)."""
    return XML_PLUGIN_NAMES.get(name, name)


class SceneError(ValueError):
    """A scene cannot be loaded or is not supported; the message names the file and the problem."""


class UnsupportedPluginError(SceneError):
    """A scene uses a Mitsuba plugin (or a plugin option) that the transport core does not implement.
    ``plugin`` may be a Mitsuba class name: the message names the XML plugin instead."""

    def __init__(self, plugin: str, where: str, detail: str = ""):
        self.plugin = xml_plugin_name(plugin)
        self.where = where
        msg = f"unsupported Mitsuba plugin {self.plugin!r} in {where}"
        super().__init__(msg + (f": {detail}" if detail else ""))
