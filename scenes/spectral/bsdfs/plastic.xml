<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral plastic: a 'λ:v' diffuse_reflectance under an rgb specular_reflectance, nonlinear, int_ior 1.6 / ext_ior 1.05, on the floor; a default-ior wall with an rgb diffuse_reflectance and no specular_reflectance.
     Parity scene of tests/test_spectral_bsdfs.py (written by hand): the BSDF under test on the floor
     (most of the view) and on the back wall, lit by an area light and a dim constant sky;
     emitters hidden from the camera, so the image is the BSDF's reflection. -->
<scene version="3.0.0">
    <default name="width" value="16"/>
    <default name="height" value="16"/>
    <default name="spp" value="16"/>
    <default name="max_depth" value="4"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world">
            <lookat origin="0, 1.4, 2.6" target="0, 0.1, -0.3" up="0, 1, 0"/>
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

    <bsdf type="plastic" id="floor_bsdf">
        <spectrum name="diffuse_reflectance" value="380:0.2, 450:0.7, 520:0.4, 600:0.8, 700:0.5, 830:0.3"/>
        <rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/>
        <float name="int_ior" value="1.6"/>
        <float name="ext_ior" value="1.05"/>
        <boolean name="nonlinear" value="true"/>
    </bsdf>
    <bsdf type="plastic" id="wall_bsdf">
        <rgb name="diffuse_reflectance" value="0.3, 0.6, 0.5"/>
    </bsdf>

    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="2"/>
        </transform>
        <ref id="floor_bsdf"/>
    </shape>
    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <scale value="2"/>
            <translate value="0, 1.5, -1.2"/>
        </transform>
        <ref id="wall_bsdf"/>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <scale value="0.6"/>
            <translate value="0.4, 2.2, 0.3"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0, 0, 0"/>
        </bsdf>
        <emitter type="area">
            <spectrum name="radiance" value="360:3, 420:9, 480:6, 550:10, 610:12, 680:7, 830:4"/>
        </emitter>
    </shape>
    <emitter type="constant">
        <rgb name="radiance" value="0.6, 0.7, 0.8"/>
    </emitter>
</scene>
