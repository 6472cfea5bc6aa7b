<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: spectra Mitsuba RGB variants render: wavelength:value pairs (emitter and reflectance), uniform, d65 (point light). -->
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
        <bsdf type="diffuse"><spectrum type="uniform" name="reflectance"><float name="value" value="0.45"/></spectrum></bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate y="0.52"/></transform>
        <bsdf type="diffuse"><spectrum name="reflectance" value="400:0.3, 500:0.5, 600:0.7, 700:0.8"/></bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><spectrum name="radiance" value="400:10, 500:12, 600:11, 700:9"/></emitter>
    </shape>
    <emitter type="point"><point name="position" x="-1.2" y="1.6" z="1.2"/><spectrum type="d65" name="intensity"><float name="scale" value="3"/></spectrum></emitter>
</scene>
