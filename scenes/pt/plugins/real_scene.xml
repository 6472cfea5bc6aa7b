<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene, several plugins together as a real scene uses them: a bitmap-textured floor, a checkerboard wall, two instances of one shapegroup (a cube and an analytic sphere), a free analytic sphere with a textured conductor colour on a mesh, an envmap sky plus an area light; the film names no rfilter (Mitsuba's default gaussian). -->
<scene version="3.0.0">
    <default name="width" value="32"/>
    <default name="height" value="32"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="6"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world"><lookat origin="0, 2.0, 5.2" target="0, 0.8, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
        </film>
    </sensor>
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="twosided" id="floor_mat">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="texture_a.png"/>
                    <transform name="to_uv"><scale x="2" y="2"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle" id="wall">
        <transform name="to_world"><scale value="3"/><translate z="-2.2"/></transform>
        <bsdf type="diffuse" id="wall_mat">
            <texture type="checkerboard" name="reflectance">
                <rgb name="color0" value="0.7, 0.65, 0.55"/>
                <rgb name="color1" value="0.2, 0.25, 0.4"/>
                <transform name="to_uv"><scale x="5" y="4"/></transform>
            </texture>
        </bsdf>
    </shape>
    <bsdf type="diffuse" id="orange"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
    <shape type="shapegroup" id="pair">
        <shape type="cube" id="block">
            <transform name="to_world"><scale x="0.45" y="0.3" z="0.4"/></transform>
            <ref id="orange"/>
        </shape>
        <shape type="sphere" id="ball">
            <transform name="to_world"><scale value="0.3"/><translate y="0.6"/></transform>
            <bsdf type="roughconductor"><float name="alpha" value="0.3"/></bsdf>
        </shape>
    </shape>
    <shape type="instance" id="left">
        <ref id="pair"/>
        <transform name="to_world"><rotate y="1" angle="30"/><translate x="-1.1" y="0.31"/></transform>
    </shape>
    <shape type="instance" id="right">
        <ref id="pair"/>
        <transform name="to_world"><scale x="1.3" y="0.8" z="1"/><rotate y="1" angle="-50"/><translate x="1.1" y="0.25" z="0.2"/></transform>
    </shape>
    <shape type="sphere" id="globe">
        <point name="center" x="0" y="0.55" z="0.6"/>
        <float name="radius" value="0.5"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.45, 0.6, 0.45"/></bsdf>
    </shape>
    <shape type="cube" id="plinth">
        <transform name="to_world"><scale x="0.35" y="0.12" z="0.35"/><translate x="0" y="0.12" z="-1.2"/></transform>
        <bsdf type="conductor">
            <texture type="checkerboard" name="specular_reflectance">
                <rgb name="color0" value="0.9, 0.8, 0.5"/>
                <rgb name="color1" value="0.5, 0.5, 0.55"/>
                <transform name="to_uv"><scale x="3" y="3"/></transform>
            </texture>
        </bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.4"/><rotate x="1" angle="90"/><translate x="0.5" y="3.0"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="10, 9.5, 8"/></emitter>
    </shape>
    <emitter type="envmap" id="sky">
        <string name="filename" value="envmap_sky.hdr"/>
        <float name="scale" value="1.0"/>
        <transform name="to_world"><rotate y="1" angle="40"/></transform>
    </emitter>
</scene>
