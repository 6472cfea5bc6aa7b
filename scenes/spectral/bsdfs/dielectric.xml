<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral dielectric with coloured lobes: a glass cube (int_ior 1.5) with an irregular
     specular_transmittance and an rgb specular_reflectance in front of a diffuse back wall and
     floor, lit by an area light and a dim constant sky; emitters hidden from the camera.
     Parity scene of tests/test_spectral_bsdfs.py (written by hand): most of the view is the wall
     and floor seen through the cube, so the transmittance enters twice. -->
<scene version="3.0.0">
    <default name="width" value="16"/>
    <default name="height" value="16"/>
    <default name="spp" value="16"/>
    <default name="max_depth" value="8"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 0.9, 3.0" target="0, 0.5, 0" up="0, 1, 0"/>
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

    <bsdf type="dielectric" id="glass_bsdf">
        <float name="int_ior" value="1.5"/>
        <spectrum name="specular_transmittance" value="380:0.9, 450:0.4, 520:0.95, 600:0.6, 700:0.85, 830:0.5"/>
        <rgb name="specular_reflectance" value="0.9, 0.7, 0.5"/>
    </bsdf>
    <bsdf type="diffuse" id="wall_bsdf">
        <rgb name="reflectance" value="0.6, 0.5, 0.4"/>
    </bsdf>

    <shape type="cube" id="glass">
        <transform name="to_world">
            <scale value="0.55"/>
            <rotate y="1" angle="30"/>
            <translate value="0, 0.55, 0"/>
        </transform>
        <ref id="glass_bsdf"/>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="3"/>
        </transform>
        <ref id="wall_bsdf"/>
    </shape>
    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <scale value="3"/>
            <translate value="0, 1.5, -1.5"/>
        </transform>
        <ref id="wall_bsdf"/>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <scale value="0.7"/>
            <translate value="0.3, 2.6, 1.2"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0, 0, 0"/>
        </bsdf>
        <emitter type="area">
            <spectrum name="radiance" value="360:4, 420:9, 480:7, 550:10, 610:11, 680:8, 830:5"/>
        </emitter>
    </shape>
    <emitter type="constant">
        <rgb name="radiance" value="0.3, 0.35, 0.4"/>
    </emitter>
</scene>
