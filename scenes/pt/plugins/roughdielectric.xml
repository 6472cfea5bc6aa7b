<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: the room seen through a rough glass slab filling the view (ggx, named bk7/air IORs, tinted), with a rough water pane (beckmann) and the box behind it; gaussian filter. -->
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
    <shape type="cube" id="slab">
        <transform name="to_world"><scale x="0.8" y="0.7" z="0.06"/><rotate x="1" angle="-14.6"/><translate x="0" y="1.82" z="3.55"/></transform>
        <bsdf type="roughdielectric" id="rough_glass">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.15"/>
            <string name="int_ior" value="bk7"/>
            <string name="ext_ior" value="air"/>
            <rgb name="specular_transmittance" value="0.9, 0.95, 1.0"/>
        </bsdf>
    </shape>
    <shape type="rectangle" id="pane">
        <transform name="to_world"><scale x="0.7" y="0.6"/><rotate y="1" angle="20"/><translate x="-0.6" y="0.7" z="1.3"/></transform>
        <bsdf type="roughdielectric" id="rough_pane">
            <float name="alpha" value="0.08"/>
            <string name="int_ior" value="water"/>
        </bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="12, 11, 9"/></emitter>
    </shape>
</scene>
