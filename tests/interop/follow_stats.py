"""Following statistics of a `dynland fly` flight log (MCAP): from 5 s after Search began to 50 s
later (or the end), the vehicle's height above its start point and its distance to the Search
standoff point (2 m behind the platform's reference point P, `planner.search_offset_behind_m`),
from the app's own telemetry and platform estimate.

    python tests/interop/follow_stats.py out/flight.mcap
"""
import json, sys, math
from mcap.reader import make_reader
veh=[]; plat=[]; fsm=[]
with open(sys.argv[1],'rb') as f:
    for sch, ch, msg in make_reader(f).iter_messages():
        d=json.loads(msg.data); t=msg.log_time/1e9
        if ch.topic=='/vehicle/state': veh.append((t,d))
        elif ch.topic=='/platform/estimate': plat.append((t,d))
        elif ch.topic=='/fsm/transition': fsm.append((t,d))
print('fsm', [(round(t,2), d['to']) for t,d in fsm])
t_search=[t for t,d in fsm if d['to']=='search'][0]
z0=veh[0][1]['p_ned_m'][2]
import bisect
pt=[t for t,_ in plat]
hs=[]; ds=[]; along=[]
for t,d in veh:
    if t < t_search+5 or t > t_search+50: continue
    i=bisect.bisect_left(pt,t); 
    if i>=len(plat): break
    p=plat[i][1]; x,y,z=d['p_ned_m']
    h=p['heading_rad']; dn=x-p['p_ne_m'][0]; de=y-p['p_ne_m'][1]
    fwd=math.cos(h)*dn+math.sin(h)*de; right=-math.sin(h)*dn+math.cos(h)*de
    hs.append(-(z-z0)); ds.append(math.hypot(fwd+2.0, right)); along.append(fwd)
import statistics as st
print('samples', len(hs), 'height above start: mean %.2f sd %.2f min %.2f max %.2f'%(st.mean(hs), st.pstdev(hs), min(hs), max(hs)))
print('distance to the standoff point (2 m behind P): mean %.2f sd %.2f max %.2f'%(st.mean(ds), st.pstdev(ds), max(ds)))
print('along-track offset from P: mean %.2f'%st.mean(along))
