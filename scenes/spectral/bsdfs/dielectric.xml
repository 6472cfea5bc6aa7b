<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral dielectric with coloured lobes: a glass cube (int_ior 1.5) with an irregular
     specular_transmittance and an rgb specular_reflectance in front of a diffuse back wall and
     floor, lit by a constant sky alone (a small light seen through the glass would make caustics
     too heavy-tailed for a mean test at this budget); the sky is hidden from the camera.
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
    <!-- Its own BSDF: Mitsuba 3.9.1 would merge shapes sharing one into a mesh without a bounding box. -->
    <bsdf type="diffuse" id="floor_bsdf">
        <rgb name="reflectance" value="0.45, 0.5, 0.55"/>
    </bsdf>

    <shape type="cube" id="glass">
        <transform name="to_world">
            <scale value="0.55"/>
            <rotate y="1" angle="30"/>
            <translate value="0, 0.62, 0"/>
        </transform>
        <ref id="glass_bsdf"/>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="3"/>
        </transform>
        <ref id="floor_bsdf"/>
    </shape>
    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <scale value="3"/>
            <translate value="0, 1.5, -1.5"/>
        </transform>
        <ref id="wall_bsdf"/>
    </shape>
    <emitter type="constant">
        <spectrum name="radiance" value="360:0.8, 420:1.6, 480:1.3, 550:1.8, 610:2.0, 680:1.5, 830:1.0"/>
    </emitter>
</scene>
