<?xml version="1.0" encoding="utf-8"?>
<!-- Plugin parity scene: a large leaf (mask, opacity 0.6, twosided diffuse) lying almost flat, lit from above, in front of the box, and a mask (0.7) around a rough glass pane; max_depth 4, so that the pass-through counts as a bounce as in Mitsuba; gaussian filter. -->
<scene version="3.0.0">
    <default name="width" value="32"/>
    <default name="height" value="32"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="4"/></integrator>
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
    <shape type="rectangle" id="leaf">
        <transform name="to_world"><scale x="1.2" y="1.0"/><rotate x="1" angle="-80"/><translate x="0" y="1.0" z="2.0"/></transform>
        <bsdf type="mask" id="leaf_mask">
            <float name="opacity" value="0.6"/>
            <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.8, 0.3"/></bsdf></bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle" id="pane">
        <transform name="to_world"><scale x="0.5" y="0.5"/><rotate y="1" angle="-30"/><translate x="0.9" y="0.6" z="0.9"/></transform>
        <bsdf type="mask" id="pane_mask">
            <float name="opacity" value="0.7"/>
            <bsdf type="roughdielectric"><float name="alpha" value="0.2"/></bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="90"/><translate y="3.2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.2, 0.2"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="12, 11, 9"/></emitter>
    </shape>
</scene>
