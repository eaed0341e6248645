<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="rE" x="22.00" y="0.00" type="priority"/>
    <node id="E_o" x="122.00" y="0.00" type="priority"/>
    <node id="rN" x="0.00" y="22.00" type="priority"/>
    <node id="N_o" x="0.00" y="122.00" type="priority"/>
    <node id="rW" x="-22.00" y="0.00" type="priority"/>
    <node id="W_o" x="-122.00" y="0.00" type="priority"/>
    <node id="rS" x="-0.00" y="-22.00" type="priority"/>
    <node id="S_o" x="-0.00" y="-122.00" type="priority"/>
    <node id="cEN" x="122.00" y="122.00" type="priority"/>
    <node id="cNW" x="-122.00" y="122.00" type="priority"/>
    <node id="cWS" x="-122.00" y="-122.00" type="priority"/>
    <node id="cSE" x="122.00" y="-122.00" type="priority"/>
</nodes>
