<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: two instances of one shapegroup (a cube with a referenced BSDF, a sphere with its own to_world and BSDF), one under a non-uniform scale. -->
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
    <bsdf type="diffuse" id="orange"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
    <shape type="shapegroup" id="pair">
        <shape type="cube" id="block">
            <transform name="to_world"><scale x="0.5" y="0.3" z="0.4"/></transform>
            <ref id="orange"/>
        </shape>
        <shape type="sphere" id="ball">
            <transform name="to_world"><scale value="0.3"/><translate y="0.6"/></transform>
            <bsdf type="roughconductor"><float name="alpha" value="0.3"/></bsdf>
        </shape>
    </shape>
    <shape type="instance" id="left">
        <ref id="pair"/>
        <transform name="to_world"><rotate y="1" angle="30"/><translate x="-0.8" y="0.31"/></transform>
    </shape>
    <shape type="instance" id="right">
        <ref id="pair"/>
        <transform name="to_world"><scale x="1.4" y="0.8" z="1"/><rotate y="1" angle="-50"/><translate x="0.9" y="0.25" z="0.3"/></transform>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="12, 11, 9"/></emitter>
    </shape>
    
</scene>
