<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral spot light with a 3200 K blackbody intensity (cutoff 25 deg, beam 15 deg: the falloff ring crosses the floor, box and wall).
     Parity scene of tests/test_spectral_emitters.py (written by hand): floor, back wall and a box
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
        <float name="fov" value="45"/>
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
    <shape type="rectangle" id="wall">
        <transform name="to_world"><scale value="2.5"/><translate z="-2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.5, 0.7"/></bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate y="0.52"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
    </shape>
    <emitter type="spot" id="spot">
        <transform name="to_world"><lookat origin="1.5, 3, 2" target="0, 0.4, 0" up="0, 1, 0"/></transform>
        <float name="cutoff_angle" value="25"/>
        <float name="beam_width" value="15"/>
        <spectrum name="intensity" type="blackbody"><float name="temperature" value="3200"/></spectrum>
    </emitter>
</scene>
