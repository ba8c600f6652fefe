import json
D='benchmarks/results/pointn_cpu_stored_goal_session40'
S='benchmarks/results/pointn_cpu_batch_session39'
pairs=[("batch 256, 1 update, cutoff 10, root 0", f"{D}/root0_b256_conditioned", f"{D}/root0_b256_task", None),
       ("batch 256, 1 update, cutoff 10, root 1", f"{D}/root1_b256_conditioned", f"{D}/root1_b256_task", None),
       ("batch 128, 2 updates, cutoff 10, root 0", f"{S}/batch128_two_updates", f"{D}/root0_b128_two_updates_task", None),
       ("batch 128, 1 update, cutoff 5, root 0", f"{S}/batch128_cutoff5_10", f"{D}/root0_b128_cutoff5_10_task", slice(0,4)),
       ("batch 128, 1 update, cutoff 10, root 0", f"{S}/batch128_cutoff5_10", f"{D}/root0_b128_cutoff5_10_task", slice(4,8))]
k=lambda v: "none" if v is None else f"{v/1000:.1f}k"
tot={"conditioned":[0,0,0],"task":[0,0,0]}
print("| setting | stored goal | env steps to 0.9, per seed | held | success at 72k |")
print("|---|---|---|---|---|")
for name,c,t,sl in pairs:
    for lab,path in (("conditioned",c),("task",t)):
        s=json.load(open(path+"/summary.json")); sl2=sl or slice(0,4)
        first=s["env_steps_to_success_0.9"][sl2]; held=s["env_steps_to_held_success_0.9"][sl2]; fin=s["success_any"][sl2]
        tot[lab][0]+=sum(v is not None for v in first); tot[lab][1]+=sum(v is not None for v in held); tot[lab][2]+=len(fin)
        print(f"| {name} | {lab} | {', '.join(map(k,first))} | {', '.join(map(k,held))} | {', '.join(f'{x:g}' for x in fin)} |")
for lab,(a,b,n) in tot.items(): print(f"{lab}: crossed {a} of {n}, held {b} of {n}")
