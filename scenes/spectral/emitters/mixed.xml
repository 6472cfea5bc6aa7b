<?xml version="1.0" encoding="utf-8"?>
<!-- Spot (rgb), directional and envmap lights together: NEE picks one of three (the envmap of envmap.xml at scale 0.4 with sampling_weight 2).
     Scene of tests/test_spectral_emitters.py (compiled loop against the numpy tracer; written by hand):
     floor and a box (diffuse). -->
<scene version="3.0.0">
    <default name="width" value="16"/>
    <default name="height" value="16"/>
    <default name="spp" value="16"/>
    <default name="max_depth" value="4"/>
    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="60"/>
        <transform name="to_world">
            <lookat origin="0, 2.2, 5" target="0, 0.9, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="2.5"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate y="0.52"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
    </shape>
    <emitter type="envmap" id="sky">
        <string name="filename" value="envmap_colours.exr"/>
        <float name="scale" value="0.4"/>
        <float name="sampling_weight" value="2"/>
        <transform name="to_world"><rotate y="1" angle="40"/></transform>
    </emitter>
    <emitter type="spot" id="spot">
        <transform name="to_world"><lookat origin="1.5, 3, 2" target="0, 0.4, 0" up="0, 1, 0"/></transform>
        <float name="cutoff_angle" value="25"/>
        <float name="beam_width" value="15"/>
        <rgb name="intensity" value="40, 30, 12"/>
    </emitter>
    <emitter type="directional" id="sun">
        <vector name="direction" value="-0.5, -1, -0.6"/>
        <spectrum name="irradiance" value="400:1.5, 470:3.5, 540:2.0, 610:4.0, 700:2.5"/>
    </emitter>
</scene>
