<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral envmap (envmap_colours.exr: 8x4 texels of saturated colours, the texels are ENV_TEXELS of tests/test_spectral_emitters.py, which checks the file; scale 1.7, turned 40 deg about y), seen directly above the floor and behind the box.
     Parity scene of tests/test_spectral_emitters.py (written by hand): floor and a box
     (diffuse) lit only by the emitter under test. -->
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
        <float name="scale" value="1.7"/>
        <transform name="to_world"><rotate y="1" angle="40"/></transform>
    </emitter>
</scene>
