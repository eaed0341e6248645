<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="r_EN" from="rE" to="rN" numLanes="1" speed="8.33" priority="3" shape="22.00,0.00 21.67,3.82 20.67,7.52 19.05,11.00 16.85,14.14 14.14,16.85 11.00,19.05 7.52,20.67 3.82,21.67 0.00,22.00"/>
    <edge id="r_NW" from="rN" to="rW" numLanes="1" speed="8.33" priority="3" shape="0.00,22.00 -3.82,21.67 -7.52,20.67 -11.00,19.05 -14.14,16.85 -16.85,14.14 -19.05,11.00 -20.67,7.52 -21.67,3.82 -22.00,0.00"/>
    <edge id="r_WS" from="rW" to="rS" numLanes="1" speed="8.33" priority="3" shape="-22.00,0.00 -21.67,-3.82 -20.67,-7.52 -19.05,-11.00 -16.85,-14.14 -14.14,-16.85 -11.00,-19.05 -7.52,-20.67 -3.82,-21.67 -0.00,-22.00"/>
    <edge id="r_SE" from="rS" to="rE" numLanes="1" speed="8.33" priority="3" shape="-0.00,-22.00 3.82,-21.67 7.52,-20.67 11.00,-19.05 14.14,-16.85 16.85,-14.14 19.05,-11.00 20.67,-7.52 21.67,-3.82 22.00,-0.00"/>
    <edge id="E_in" from="E_o" to="rE" numLanes="1" speed="13.89" priority="2"/>
    <edge id="E_out" from="rE" to="E_o" numLanes="1" speed="13.89" priority="2"/>
    <edge id="N_in" from="N_o" to="rN" numLanes="1" speed="13.89" priority="2"/>
    <edge id="N_out" from="rN" to="N_o" numLanes="1" speed="13.89" priority="2"/>
    <edge id="W_in" from="W_o" to="rW" numLanes="1" speed="13.89" priority="2"/>
    <edge id="W_out" from="rW" to="W_o" numLanes="1" speed="13.89" priority="2"/>
    <edge id="S_in" from="S_o" to="rS" numLanes="1" speed="13.89" priority="2"/>
    <edge id="S_out" from="rS" to="S_o" numLanes="1" speed="13.89" priority="2"/>
    <edge id="o_ENa" from="E_o" to="cEN" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_ENb" from="cEN" to="N_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_NEa" from="N_o" to="cEN" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_NEb" from="cEN" to="E_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_NWa" from="N_o" to="cNW" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_NWb" from="cNW" to="W_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_WNa" from="W_o" to="cNW" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_WNb" from="cNW" to="N_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_WSa" from="W_o" to="cWS" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_WSb" from="cWS" to="S_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_SWa" from="S_o" to="cWS" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_SWb" from="cWS" to="W_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_SEa" from="S_o" to="cSE" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_SEb" from="cSE" to="E_o" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_ESa" from="E_o" to="cSE" numLanes="1" speed="13.89" priority="1"/>
    <edge id="o_ESb" from="cSE" to="S_o" numLanes="1" speed="13.89" priority="1"/>
    <roundabout nodes="rE rN rW rS" edges="r_EN r_NW r_WS r_SE"/>
</edges>
