<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: wavelength:value spectra in more slots: conductor eta/k and specular_reflectance, plastic diffuse_reflectance, dielectric transmittance, constant and point emitters. -->
<scene version="3.0.0">
    <default name="width" value="32"/>
    <default name="height" value="32"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 2.2, 5" target="0, 0.9, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="2.5"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
    <shape type="rectangle" id="wall">
        <transform name="to_world"><scale value="2.5"/><translate z="-2"/></transform>
        <bsdf type="plastic"><spectrum name="diffuse_reflectance" value="400:0.2, 550:0.5, 700:0.3"/><spectrum name="specular_reflectance" value="0.9"/></bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate y="0.52"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.25"/><spectrum name="eta" value="400:1.5, 550:0.9, 700:0.3"/><spectrum name="k" value="400:2.0, 550:2.6, 700:3.8"/><spectrum name="specular_reflectance" value="400:0.8, 700:0.95"/></bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><spectrum name="radiance" value="400:10, 500:12, 600:11, 700:9"/></emitter>
    </shape>
    <emitter type="point"><point name="position" x="-1.2" y="1.6" z="1.2"/><spectrum name="intensity" value="400:2, 550:3, 700:4"/></emitter>
    <emitter type="constant"><spectrum name="radiance" value="400:0.1, 700:0.05"/></emitter>
    <shape type="sphere" id="glass"><point name="center" x="0.9" y="0.35" z="0.8"/><float name="radius" value="0.35"/>
        <bsdf type="dielectric"><spectrum name="specular_transmittance" value="400:0.6, 700:0.95"/></bsdf>
    </shape>
</scene>
