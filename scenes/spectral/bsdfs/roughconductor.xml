<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral roughconductor: GGX gold (material 'Au': irregular eta/k) with a regular specular_reflectance on the floor; a Beckmann wall with a uniform eta, a 'λ:v' k, an rgb specular_reflectance and visible-normal sampling off.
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

    <bsdf type="roughconductor" id="floor_bsdf">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="0.2"/>
        <string name="material" value="Au"/>
        <spectrum name="specular_reflectance" type="regular">
            <float name="wavelength_min" value="380"/>
            <float name="wavelength_max" value="780"/>
            <string name="values" value="0.75, 0.9, 0.8, 0.95, 0.85"/>
        </spectrum>
    </bsdf>
    <bsdf type="roughconductor" id="wall_bsdf">
        <string name="distribution" value="beckmann"/>
        <float name="alpha" value="0.35"/>
        <boolean name="sample_visible" value="false"/>
        <spectrum name="eta" value="1.4"/>
        <spectrum name="k" value="380:3.5, 450:3.0, 550:2.2, 650:3.4, 830:4.0"/>
        <rgb name="specular_reflectance" value="0.9, 0.6, 0.4"/>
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
