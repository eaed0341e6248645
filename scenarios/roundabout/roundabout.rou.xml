<?xml version="1.0" encoding="UTF-8"?>
<routes>
    <vType id="car" vClass="passenger" length="4.5" width="1.8" accel="2.6" decel="4.5" sigma="0.5" speedDev="0.1" color="0.7,0.7,0.7"/>
    <vType id="van" vClass="passenger" length="6.0" width="2.1" accel="2.0" decel="4.5" sigma="0.5" speedDev="0.1" color="0.5,0.5,0.8"/>
    <vType id="connected" vClass="passenger" length="4.6" width="1.85" accel="2.6" decel="4.5" sigma="0.3" speedDev="0.05" color="1,0.2,0.2"/>
    <vTypeDistribution id="background" vTypes="car van" probabilities="0.85 0.15"/>
    <route id="bg_EN" edges="E_in r_EN N_out"/>
    <route id="bg_EW" edges="E_in r_EN r_NW W_out"/>
    <route id="bg_ES" edges="E_in r_EN r_NW r_WS S_out"/>
    <route id="bg_NE" edges="N_in r_NW r_WS r_SE E_out"/>
    <route id="bg_NW" edges="N_in r_NW W_out"/>
    <route id="bg_NS" edges="N_in r_NW r_WS S_out"/>
    <route id="bg_WE" edges="W_in r_WS r_SE E_out"/>
    <route id="bg_WN" edges="W_in r_WS r_SE r_EN N_out"/>
    <route id="bg_WS" edges="W_in r_WS S_out"/>
    <route id="bg_SE" edges="S_in r_SE E_out"/>
    <route id="bg_SN" edges="S_in r_SE r_EN N_out"/>
    <route id="bg_SW" edges="S_in r_SE r_EN r_NW W_out"/>
    <route id="loop_cv1" edges="W_in r_WS r_SE r_EN r_NW r_WS S_out o_SWa o_SWb" repeat="20"/>
    <route id="loop_cv2" edges="N_in r_NW r_WS r_SE r_EN r_NW W_out o_WNa o_WNb" repeat="20"/>
    <route id="loop_cv3" edges="E_in r_EN r_NW r_WS r_SE r_EN N_out o_NEa o_NEb" repeat="20"/>
    <route id="loop_cv4" edges="S_in r_SE r_EN r_NW r_WS r_SE E_out o_ESa o_ESb" repeat="20"/>
    <route id="loop_cv5" edges="W_in r_WS r_SE r_EN r_NW r_WS r_SE r_EN N_out o_NWa o_NWb" repeat="20"/>
    <route id="loop_cv6" edges="E_in r_EN r_NW r_WS r_SE r_EN r_NW r_WS S_out o_SEa o_SEb" repeat="20"/>
    <flow id="f_EN" type="background" route="bg_EN" begin="0" end="3600" period="exp(0.03000)" departLane="best" departSpeed="max"/>
    <flow id="f_EW" type="background" route="bg_EW" begin="0" end="3600" period="exp(0.04500)" departLane="best" departSpeed="max"/>
    <flow id="f_ES" type="background" route="bg_ES" begin="0" end="3600" period="exp(0.02500)" departLane="best" departSpeed="max"/>
    <flow id="f_NE" type="background" route="bg_NE" begin="0" end="3600" period="exp(0.02500)" departLane="best" departSpeed="max"/>
    <flow id="f_NW" type="background" route="bg_NW" begin="0" end="3600" period="exp(0.03000)" departLane="best" departSpeed="max"/>
    <flow id="f_NS" type="background" route="bg_NS" begin="0" end="3600" period="exp(0.04500)" departLane="best" departSpeed="max"/>
    <flow id="f_WE" type="background" route="bg_WE" begin="0" end="3600" period="exp(0.04500)" departLane="best" departSpeed="max"/>
    <flow id="f_WN" type="background" route="bg_WN" begin="0" end="3600" period="exp(0.02500)" departLane="best" departSpeed="max"/>
    <flow id="f_WS" type="background" route="bg_WS" begin="0" end="3600" period="exp(0.03000)" departLane="best" departSpeed="max"/>
    <flow id="f_SE" type="background" route="bg_SE" begin="0" end="3600" period="exp(0.03000)" departLane="best" departSpeed="max"/>
    <flow id="f_SN" type="background" route="bg_SN" begin="0" end="3600" period="exp(0.04500)" departLane="best" departSpeed="max"/>
    <flow id="f_SW" type="background" route="bg_SW" begin="0" end="3600" period="exp(0.02500)" departLane="best" departSpeed="max"/>
    <vehicle id="cv1" type="connected" route="loop_cv1" depart="0.0" departLane="best" departSpeed="max"/>
    <vehicle id="cv2" type="connected" route="loop_cv2" depart="1.0" departLane="best" departSpeed="max"/>
    <vehicle id="cv3" type="connected" route="loop_cv3" depart="2.0" departLane="best" departSpeed="max"/>
    <vehicle id="cv4" type="connected" route="loop_cv4" depart="3.0" departLane="best" departSpeed="max"/>
    <vehicle id="cv5" type="connected" route="loop_cv5" depart="6.0" departLane="best" departSpeed="max"/>
    <vehicle id="cv6" type="connected" route="loop_cv6" depart="8.0" departLane="best" departSpeed="max"/>
</routes>
