<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: bitmap diffuse reflectance: bilinear/repeat sRGB floor (twosided, to_uv), nearest/mirror wall, bilinear/clamp raw cube; gaussian filter. -->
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
        </film>
    </sensor>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="2.5"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="twosided" id="floor_mat">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="texture_a.png"/>
                    <transform name="to_uv"><scale x="1.5" y="1.5"/><translate x="-0.2" y="0.1"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle" id="wall">
        <transform name="to_world"><scale value="2.5"/><translate z="-2"/></transform>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="texture_b.png"/>
                <string name="filter_type" value="nearest"/>
                <string name="wrap_mode" value="mirror"/>
                <transform name="to_uv"><scale x="2.5" y="2.5"/><translate x="-0.5" y="-0.5"/></transform>
            </texture>
        </bsdf>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world"><scale value="0.5"/><rotate y="1" angle="30"/><translate y="0.52"/></transform>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="texture_c.png"/>
                <string name="wrap_mode" value="clamp"/>
                <boolean name="raw" value="true"/>
                <transform name="to_uv"><scale x="1.6" y="1.6"/><translate x="-0.3" y="-0.3"/></transform>
            </texture>
        </bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="12, 11, 9"/></emitter>
    </shape>
</scene>
