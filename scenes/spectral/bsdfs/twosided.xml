<?xml version="1.0" encoding="utf-8"?>
<!-- Spectral twosided, every shape seen from its back side (shading normal away from the camera): twosided(plastic, 'λ:v' diffuse_reflectance, nonlinear) on the floor, twosided(roughconductor GGX 0.2, Cu, irregular specular_reflectance) on the back wall, twosided(conductor Au) on a tilted panel.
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

    <bsdf type="twosided" id="floor_bsdf">
        <bsdf type="plastic">
            <spectrum name="diffuse_reflectance" value="380:0.2, 450:0.7, 520:0.4, 600:0.8, 700:0.5, 830:0.3"/>
            <float name="int_ior" value="1.6"/>
            <boolean name="nonlinear" value="true"/>
        </bsdf>
    </bsdf>
    <bsdf type="twosided" id="wall_bsdf">
        <bsdf type="roughconductor">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.2"/>
            <string name="material" value="Cu"/>
            <spectrum name="specular_reflectance" type="irregular">
                <string name="wavelengths" value="400, 550, 700"/>
                <string name="values" value="0.6, 0.95, 0.8"/>
            </spectrum>
        </bsdf>
    </bsdf>
    <bsdf type="twosided" id="panel_bsdf">
        <bsdf type="conductor"><string name="material" value="Au"/></bsdf>
    </bsdf>

    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <scale value="2"/>
        </transform>
        <ref id="floor_bsdf"/>
    </shape>
    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <rotate y="1" angle="180"/>
            <scale value="2"/>
            <translate value="0, 1.5, -1.2"/>
        </transform>
        <ref id="wall_bsdf"/>
    </shape>
    <shape type="rectangle" id="panel">
        <transform name="to_world">
            <scale value="0.35"/>
            <rotate x="1" angle="-130"/>
            <rotate y="1" angle="25"/>
            <translate value="-0.6, 0.45, 0.2"/>
        </transform>
        <ref id="panel_bsdf"/>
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
